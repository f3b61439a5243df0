"""A local detour: from the current joints round a new obstacle, back onto the plan.

When an obstacle with no memory makes part of a plan unsafe, the rest of the plan past it is
usually still good. :func:`detour` looks for the shortest two-segment path ``q_now -> via ->
q_k`` that rejoins the plan at one of its later waypoints ``k`` (the nearest first; the goal
last), every state on it (sampled every ``resolution`` rad) free in the planning space (the
memories' checks and the new obstacles' :attr:`~VisualMotorSpace.extra_checks`). The via
points are the straight line's midpoint pushed ``r`` rad along each direction orthogonal to
the line (both signs), ``r`` in ``radii``, then ``n_random`` random directions. The checks are
lazy: every via point first (in one batch), then the candidates whose via point is free,
shortest first, each path's states in one batch (the memory's predictions, then the
constraints of all at once, and the new obstacles' ``screen``, their checks batched).
The search is bounded by ``max_checks`` state predictions, not by the clock, so it gives the
same answer on a busy machine.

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
        State predictions in all (the search's budget).
    max_rejoin : int
        Later waypoints of the plan tried as the rejoin point (the goal is always tried too).
    resolution : float
        Joint spacing (rad) of the states checked along each segment.
    """

    radii: tuple[float, ...] = (0.04, 0.08, 0.12, 0.18)
    n_random: int = 16
    max_checks: int = 800
    max_rejoin: int = 3
    resolution: float = 0.03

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


class _Checker:
    """Exact checks of many states at once: the memory's predictions of the states, then the
    space's constraints and the new obstacles' checks, each in one batch."""

    def __init__(self, space: VisualMotorSpace, screen: Screen | None, budget: _Budget) -> None:
        self.space, self.screen, self.budget = space, screen, budget
        self.m = space.predictor.n_features

    def states(self, Q: Array) -> list[State | None]:
        """The valid state at each row of ``Q`` (B, N) or None (also once the budget is out:
        the first ``budget.left`` rows are predicted, in one batch)."""
        out: list[State | None] = [None] * len(Q)
        n = max(0, min(len(Q), self.budget.left))
        self.budget.left -= n
        self.budget.used += n
        if n == 0:
            return out
        Fa, Ja, pred = self.space.predictor.predict_rows_unchecked(np.asarray(Q[:n], float))
        rows = np.flatnonzero(pred)
        if not rows.size:
            return out
        Qr, F, Js = Q[rows], Fa[rows], Ja[rows]
        ok = self.space.free_batch(Qr, F)
        if self.screen is not None:
            ok &= np.asarray(self.screen(Qr, F[:, : self.m]), bool)
        for j, i in enumerate(rows):
            if ok[j]:
                out[i] = State(Qr[j], F[j], Js[j])
        return out

    def path(self, pts: Sequence[Array], resolution: float) -> list[State] | None:
        """The states after ``pts[0]`` along the polyline ``pts`` (None: one is invalid)."""
        Q = []
        for a, b in zip(pts[:-1], pts[1:], strict=True):
            n = max(1, int(np.ceil(np.max(np.abs(b - a)) / resolution)))
            Q.append(a + np.linspace(0.0, 1.0, n + 1)[1:, None] * (b - a))
        states = self.states(np.vstack(Q))
        if any(s is None for s in states):
            return None
        return [s for s in states if s is not None]


def _directions(d: Array, n_random: int, rng: np.random.Generator) -> list[Array]:
    """Unit offsets orthogonal to ``d`` (N,): a basis of the complement, both signs, then
    random ones."""
    N = d.size
    u = d / max(float(np.linalg.norm(d)), 1e-12)
    # The complement of u: the last N - 1 right singular vectors of u as a row.
    _, _, vt = np.linalg.svd(u[None, :])
    out = [s * vt[i] for i in range(1, N) for s in (1.0, -1.0)]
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
        at once, used instead of ``space.extra_checks`` one state at a time (the same checks,
        batched; the memory's constraints are always the space's, batched too).

    Returns
    -------
    Plan or None
        ``status`` ``"exact_solution"``, ``planner`` ``"detour"``, ``iterations`` the state
        predictions made; None when no candidate is free within the budget.
    """
    t0 = time.perf_counter()
    st = settings if settings is not None else DetourSettings()
    rng = np.random.default_rng(rng) if not isinstance(rng, np.random.Generator) else rng
    q_now = np.asarray(q_now, float)
    budget = _Budget(st.max_checks)
    checker = _Checker(space, screen, budget)
    start = checker.states(q_now[None])[0]
    if start is None:
        return None
    W = current.n_waypoints
    ks = [int(k) for k in rejoin if 0 <= int(k) < W][: st.max_rejoin]
    if W - 1 not in ks:
        ks.append(W - 1)
    first = min(ks)
    free_from: list[NDArray[np.bool_]] = []

    def rest_free(k: int) -> bool:
        # Every waypoint from the first candidate on, checked once (one batch).
        if not free_from:
            free_from.append(space.states_batch(np.asarray(current.q[first:], float))[2])
        return bool(free_from[0][k - first:].all())

    cands: list[tuple[float, int, Array | None]] = []
    for k in ks:
        qk = current.q[k]
        d = qk - q_now
        cands.append((float(np.linalg.norm(d)), k, None))
        mid = q_now + 0.5 * d
        for e in _directions(d, st.n_random, rng):
            for r in st.radii:
                via = mid + r * e
                length = float(np.linalg.norm(via - q_now) + np.linalg.norm(qk - via))
                cands.append((length, k, via))
    # Shortest first; ties keep the order built (the nearer rejoin point first). The via
    # points are checked first, all at once, in that order.
    order = sorted(range(len(cands)), key=lambda i: (cands[i][0], i))
    with_via = [i for i in order if cands[i][2] is not None]
    via_ok = dict.fromkeys(order, True)
    got = checker.states(np.array([cands[i][2] for i in with_via]))
    via_ok.update({i: g is not None for i, g in zip(with_via, got, strict=True)})
    for i in order:
        if budget.left <= 0:
            break
        _, k, via = cands[i]
        if not via_ok[i] or not rest_free(k):
            continue
        pts = [q_now, current.q[k]] if via is None else [q_now, via, current.q[k]]
        states = checker.path(pts, st.resolution)
        if states is None:
            continue
        # The rejoin waypoint itself is the old plan's.
        return _joined(space, current, [start, *states[:-1]], k, budget.used,
                       time.perf_counter() - t0)
    return None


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
