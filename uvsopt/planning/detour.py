"""A local detour: from the current joints round a new obstacle, back onto the plan.

When an obstacle with no memory makes part of a plan unsafe, the rest of the plan past it is
usually still good. :func:`detour` looks for the shortest two-segment path ``q_now -> via ->
q_k`` that rejoins the plan at one of its later waypoints ``k`` (the nearest first; the goal
last), every state on it (sampled every ``resolution`` rad) free in the planning space (the
memories' checks and the new obstacles' :attr:`~VisualMotorSpace.extra_checks`). The via
points are the straight line's midpoint pushed ``r`` rad along each direction orthogonal to
the line (both signs), ``r`` in ``radii``, then ``n_random`` random directions; candidates are
tried shortest first, lazily (the via point, then the segments, each stopping at its first
invalid state), and the search is bounded by ``max_checks`` state checks, not by the clock,
so it gives the same answer on a busy machine. With a ``screen`` (the new obstacles' checks
of many states at once), all candidates are first screened in one batch with the features
linearised at the current joints; only those that pass are checked exactly, state by state.

The path is a :class:`~uvsopt.planning.result.Plan` whose waypoints are the detour's states
followed by the rest of the old plan, with the space's predictions at the new states.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import check_positive
from uvsopt.planning.result import Plan
from uvsopt.planning.space import State, VisualMotorSpace

__all__ = ["DetourSettings", "detour"]

Array = NDArray[np.float64]
#: The new obstacles' checks of many states at once: ``(q (B, N), s (B, M)) -> bool (B,)``.
Screen = Callable[[Array, Array], NDArray[np.bool_]]


@dataclass(frozen=True)
class DetourSettings:
    """The local detour search's budget and candidates.

    Attributes
    ----------
    radii : tuple of float
        Offsets (rad) of the via point from the straight line's midpoint.
    n_random : int
        Random offset directions tried after the orthogonal ones (each at every radius).
    max_checks : int
        State checks in all (the search's budget).
    max_rejoin : int
        Later waypoints of the plan tried as the rejoin point (the goal is always tried too).
    resolution : float
        Joint spacing (rad) of the states checked along each segment.
    """

    radii: tuple[float, ...] = (0.03, 0.06, 0.1, 0.15, 0.2)
    n_random: int = 24
    max_checks: int = 200
    max_rejoin: int = 3
    resolution: float = 0.02

    def __post_init__(self) -> None:
        if not self.radii:
            raise ValueError("radii must not be empty")
        for r in self.radii:
            check_positive(r, "radii")
        check_positive(self.n_random, "n_random", integer=True, allow_zero=True)
        check_positive(self.max_checks, "max_checks", integer=True)
        check_positive(self.max_rejoin, "max_rejoin", integer=True)
        check_positive(self.resolution, "resolution")


class _Budget:
    def __init__(self, n: int) -> None:
        self.left = n
        self.used = 0


def _segment(space: VisualMotorSpace, a: Array, b: Array, resolution: float,
             budget: _Budget) -> list[State] | None:
    """The valid states after ``a`` up to ``b`` (None: one is invalid, or the budget is out)."""
    n = max(1, int(np.ceil(np.max(np.abs(b - a)) / resolution)))
    out = []
    for u in np.linspace(0.0, 1.0, n + 1)[1:]:
        if budget.left <= 0:
            return None
        budget.left -= 1
        budget.used += 1
        st = space.state(a + u * (b - a))
        if st is None:
            return None
        out.append(st)
    return out


def _directions(d: Array, n_random: int, rng: np.random.Generator) -> list[Array]:
    """Unit offsets orthogonal to ``d`` (N,): a basis of the complement, both signs, then
    random ones."""
    N = d.size
    u = d / max(float(np.linalg.norm(d)), 1e-12)
    # The complement of u: the last N - 1 right singular vectors of u as a row.
    _, _, vt = np.linalg.svd(u[None, :])
    basis = [vt[i] for i in range(1, N)]
    out = [s * b for b in basis for s in (1.0, -1.0)]
    for _ in range(n_random):
        r = rng.standard_normal(N)
        r -= (r @ u) * u
        nr = float(np.linalg.norm(r))
        if nr > 1e-9:
            out.append(r / nr)
    return out


def detour(space: VisualMotorSpace, current: Plan, q_now: Array, rejoin: Sequence[int],
           settings: DetourSettings | None = None,
           rng: np.random.Generator | int | None = None,
           screen: Screen | None = None) -> Plan | None:
    """A detour from ``q_now`` (N,) rejoining ``current`` at one of the waypoints ``rejoin``.

    Parameters
    ----------
    space : VisualMotorSpace
        The space with the new obstacles' checks (:meth:`VisualMotorSpace.with_checks`).
    current : Plan
        The plan followed; its waypoints from the rejoin point on must be free in ``space``
        (waypoints of ``rejoin`` whose rest is not are skipped).
    q_now : ndarray, shape (N,)
        The current joints (a free state of ``space``: otherwise None is returned).
    rejoin : sequence of int
        Candidate waypoint indices of ``current``, in the order to try them (the first
        ``settings.max_rejoin``; the last waypoint, the goal, is tried last in any case).
    settings : DetourSettings, optional
    rng : Generator, int or None
        Random offset directions.
    screen : callable, optional
        ``screen(q (B, N), s (B, M)) -> bool (B,)``: the new obstacles' checks of many states
        at once. Given, every candidate's states are first screened at once with the
        features linearised at ``q_now`` (the memory's prediction and Jacobian there) and
        ``screen``; only candidates that pass are checked state by state (in ``space``,
        exactly), shortest first.

    Returns
    -------
    Plan or None
        ``status`` ``"exact_solution"``, ``planner`` ``"detour"``, ``iterations`` the state
        checks made; None when no candidate is free within the budget.
    """
    t0 = time.perf_counter()
    st = settings if settings is not None else DetourSettings()
    rng = np.random.default_rng(rng) if not isinstance(rng, np.random.Generator) else rng
    q_now = np.asarray(q_now, float)
    budget = _Budget(st.max_checks)
    budget.left -= 1
    budget.used += 1
    start = space.state(q_now)
    if start is None:
        return None
    W = current.n_waypoints
    ks = [int(k) for k in rejoin if 0 <= int(k) < W][: st.max_rejoin]
    if W - 1 not in ks:
        ks.append(W - 1)
    free_rest: dict[int, bool] = {}

    def rest_free(k: int) -> bool:
        if k not in free_rest:
            free_rest[k] = all(space.state(np.asarray(x, float)) is not None
                               for x in current.q[k:])
        return free_rest[k]

    cands: list[tuple[float, int, Array | None]] = []
    for k in ks:
        qk = current.q[k]
        d = qk - q_now
        cands.append((float(np.linalg.norm(d)), k, None))
        mid = q_now + 0.5 * d
        vias = [mid + r * e for e in _directions(d, st.n_random, rng) for r in st.radii]
        for via in vias:
            length = float(np.linalg.norm(via - q_now) + np.linalg.norm(qk - via))
            cands.append((length, k, via))
    keep = np.ones(len(cands), dtype=bool)
    if screen is not None:
        keep = _screened(space, start, current, cands, st.resolution, screen)
    # Shortest first; ties keep the order built (the nearer rejoin point first).
    order = sorted(np.flatnonzero(keep).tolist(), key=lambda i: (cands[i][0], i))
    for i in order:
        if budget.left <= 0:
            break
        _, k, via = cands[i]
        if not rest_free(k):
            continue
        states: list[State] = []
        if via is not None:
            budget.left -= 1
            budget.used += 1
            if space.state(via) is None:
                continue
            head = _segment(space, q_now, via, st.resolution, budget)
            if head is None:
                continue
            states += head
        tail = _segment(space, states[-1].q if states else q_now, current.q[k],
                        st.resolution, budget)
        if tail is None:
            continue
        states += tail[:-1]  # the rejoin waypoint itself is the old plan's
        return _joined(space, current, [start, *states], k, budget.used,
                       time.perf_counter() - t0)
    return None


def _screened(space: VisualMotorSpace, start: State, current: Plan,
              cands: list[tuple[float, int, Array | None]], resolution: float,
              screen: Screen) -> NDArray[np.bool_]:
    """Which candidates pass with every feature linearised at the start (one batch)."""
    rows: list[Array] = []
    owner: list[NDArray[np.intp]] = []
    for i, (_, k, via) in enumerate(cands):
        pts = [start.q, current.q[k]] if via is None else [start.q, via, current.q[k]]
        for a, b in zip(pts[:-1], pts[1:], strict=True):
            n = max(1, int(np.ceil(np.max(np.abs(b - a)) / resolution)))
            u = np.linspace(0.0, 1.0, n + 1)[1:, None]
            rows.append(a + u * (b - a))
            owner.append(np.full(n, i, dtype=np.intp))
    Q = np.vstack(rows)
    who = np.concatenate(owner)
    F = start.f[None] + (Q - start.q) @ start.J.T
    ok = space.free_batch(Q, F)
    ok &= np.asarray(screen(Q, F[:, : space.predictor.n_features]), bool)
    bad = np.zeros(len(cands), dtype=bool)
    np.logical_or.at(bad, who, ~ok)
    return ~bad


def _joined(space: VisualMotorSpace, current: Plan, states: list[State], k: int,
            checks: int, seconds: float) -> Plan:
    """The plan: the detour's states, then ``current`` from waypoint ``k`` on."""
    pred = space.predictor
    q = np.array([x.q for x in states])
    f = np.array([x.f for x in states])
    J = np.array([x.J for x in states])
    s, s_obs = pred.split(f)
    Js, J_obs = pred.split(J.transpose(0, 2, 1))
    return dataclasses.replace(
        current, status="exact_solution",
        q=np.vstack([q, current.q[k:]]), s=np.vstack([s, current.s[k:]]),
        J=np.concatenate([Js.transpose(0, 2, 1), current.J[k:]]),
        s_obstacles=tuple(np.vstack([a, b[k:]]) for a, b in zip(s_obs, current.s_obstacles,
                                                                strict=True)),
        J_obstacles=tuple(np.concatenate([a.transpose(0, 2, 1), b[k:]]) for a, b in zip(
            J_obs, current.J_obstacles, strict=True)),
        planning_time=seconds, search_time=seconds, shortcut_time=0.0, iterations=int(checks),
        raw_waypoints=len(states) + 1, planner="detour", total_time=seconds,
    )
