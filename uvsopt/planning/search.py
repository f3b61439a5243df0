"""The search of UVSBiRRT (Algorithms 4 and 5) and of the single-tree UVSRRT, with shortcuts.

Trees of visual-motor states ``(q, s, J, obstacle features)`` grow by UVS-law walks
``dq = -lambda J^+ (s - s_rand)`` toward robustified free samples of the target memory; every
step of a walk is checked by the :class:`~uvsopt.planning.space.VisualMotorSpace`.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uvsopt.control.law import uvs_step_unchecked
from uvsopt.planning.settings import UVSPlannerSettings
from uvsopt.planning.space import State, VisualMotorSpace

__all__ = ["SearchOutcome", "SearchTree", "regrown", "search"]

logger = logging.getLogger(__name__)

Array = NDArray[np.float64]
IntArray = NDArray[np.intp]

# Walk outcomes (Algorithm 4).
TRAPPED, ADVANCED, REACHED = "trapped", "advanced", "reached"

# A walk whose image error has not fallen by this many pixels in _STALL_STEPS steps is stuck.
_STALL_PX = 1e-3
_STALL_STEPS = 5
# Walk steps predicted ahead and checked in one batch (lazy validity checks).
_CHECK_EVERY = 8
# Steps of the first batch (the batches then double up to _CHECK_EVERY).
_FIRST_CHECK = 1
# A shortcut segment holds at most this many states per waypoint it replaces, and its
# spacing is refined at most this many times to meet the step bounds.
_SEGMENT_GROWTH = 2.0
_SEGMENT_REFINE = 4
# Nodes of an earlier goal tree taken into a new search at most (the first ones: near its root).
_REUSED_NODES = 1500
# Largest cond(J) of a walk step solved by the normal equations (else by the SVD).
_NORMAL_COND = 1e4


class SearchTree:
    """A search tree of visual-motor states in growable arrays (``n`` nodes filled)."""

    def __init__(self, root: State, key: Callable[[Array, Array], Array], m: int) -> None:
        cap = 256
        N, M_all = root.J.shape[1], root.f.shape[0]
        self._key, self._m = key, m
        self.q = np.empty((cap, N))
        self.f = np.empty((cap, M_all))
        self.J = np.empty((cap, M_all, N))
        self.parent = np.empty(cap, dtype=np.intp)
        self.keys = np.empty((cap, key(root.q, root.f[:m]).size))
        self.n = 0
        self.add(root, -1)

    def add(self, st: State, parent: int) -> int:
        if self.n == self.q.shape[0]:
            for name in ("q", "f", "J", "parent", "keys"):
                old = getattr(self, name)
                new = np.empty((2 * old.shape[0],) + old.shape[1:], dtype=old.dtype)
                new[: self.n] = old[: self.n]
                setattr(self, name, new)
        i = self.n
        self.q[i], self.f[i], self.J[i], self.parent[i] = st.q, st.f, st.J, parent
        self.keys[i] = self._key(st.q, st.f[: self._m])
        self.n = i + 1
        return i

    def state(self, i: int) -> State:
        return State(self.q[i], self.f[i], self.J[i])

    def nearest(self, q: Array, s: Array) -> int:
        """The node nearest to the state (q, s) (s: target features) in the tree's metric."""
        diff = self.keys[: self.n] - self._key(q, s)
        return int(np.argmin(np.einsum("ij,ij->i", diff, diff)))

    def branch(self, i: int) -> list[int]:
        """Node indices from the root to node i."""
        out = []
        while i >= 0:
            out.append(i)
            i = int(self.parent[i])
        return out[::-1]


def _walk(
    space: VisualMotorSpace,
    start: State,
    s_target: Array,
    q_target: Array,
    settings: UVSPlannerSettings,
    max_steps: int,
    check_every: int | None = _CHECK_EVERY,
    max_length: float | None = None,
    key_scale: float = 0.0,
) -> tuple[str, list[State]]:
    """EXTENDUVSRRT's inner loop: UVS steps from ``start`` toward the image ``s_target``.

    Returns the outcome and the valid states reached (not including ``start``): REACHED when
    within epsilon of ``s_target`` (and ``max_step`` of ``q_target``), TRAPPED when the next
    step violated a constraint, ADVANCED when the horizon ended or the walk stalled.

    The checks are lazy: the walk predicts steps ahead and checks them in one batch, keeping
    the valid prefix; the batches grow from one step to ``check_every`` (1, 2, 4, ...: a walk
    trapped at its first step predicts no step it discards). A step does not depend on
    whether the one before it was valid, so the outcome and the states are those of a walk
    that checks every step before taking the next. ``check_every=None``: no state is checked
    (the caller checks them, and only when it would use them); TRAPPED then means only that
    nothing could be predicted.

    ``max_length``: the walk gives up (ADVANCED) once the visual-motor length it has covered
    (as :func:`_length`, joints scaled by ``key_scale``) plus its distance to the target
    reaches this: by the triangle inequality a chain through it to the target could not be
    shorter (the shortcut's bound).
    """
    M = space.predictor.n_features
    eps, joint_tol = settings.epsilon, settings.max_step
    predict = space.predictor.predict_unchecked
    states: list[State] = []
    checked = 0
    batch = min(_FIRST_CHECK, check_every or 1)

    def verified(outcome: str) -> tuple[str, list[State]] | None:
        """Check the pending states; the walk's end if one is invalid (or ``outcome``)."""
        nonlocal checked
        if check_every is not None and checked < len(states):
            pending = states[checked:]
            free = space.free_batch(np.array([st.q for st in pending]),
                                    np.array([st.f for st in pending]))
            if not free.all():
                return TRAPPED, states[: checked + int(np.argmin(free))]
            checked = len(states)
        return (outcome, states) if outcome else None

    st = start
    best, since = np.inf, 0
    covered = 0.0
    for _ in range(max_steps + 1):
        s, J = st.f[:M], st.J[:M]
        diff = s - s_target
        e = diff.reshape(-1, 2)
        err = float(np.sqrt(np.einsum("ij,ij->i", e, e)).max())
        if err <= eps and float(np.max(np.abs(st.q - q_target))) <= joint_tol:
            return verified(REACHED)  # type: ignore[return-value]
        if len(states) == max_steps:
            break
        if max_length is not None:
            dq_t = key_scale * (st.q - q_target)
            if covered + np.sqrt(diff @ diff + dq_t @ dq_t) > max_length:
                break
        if err < best - _STALL_PX:
            best, since = err, 0
        else:
            since += 1
            if since >= _STALL_STEPS:
                break
        dq = _uvs_step(J, s, s_target, settings.gain, settings.max_step)
        dq *= _image_step_scale(st.J @ dq, M, settings.max_image_step)
        if not np.abs(dq).max() > 1e-12:
            break
        q = st.q + dq
        out, _, _ = predict(q, dq)
        if out is None:
            return verified(TRAPPED)  # type: ignore[return-value]
        if max_length is not None:
            ds, dqs = out[0][:M] - s, key_scale * dq
            covered += float(np.sqrt(ds @ ds + dqs @ dqs))
        st = State(q, out[0], out[1])
        states.append(st)
        if check_every is not None and len(states) - checked >= batch:
            end = verified("")
            if end is not None:
                return end
            batch = min(2 * batch, check_every)
    return verified(ADVANCED)  # type: ignore[return-value]


def _uvs_step(J: Array, s: Array, s_target: Array, gain: float, max_step: float) -> Array:
    """:func:`~uvsopt.control.law.uvs_step_unchecked`, by the normal equations when ``J`` is
    finite and well conditioned (the pseudo-inverse's answer, about half the cost of its SVD).

    The least-squares step of a full-column-rank ``J`` solves ``J^T J dq = J^T e``; with
    ``cond(J)`` below ``_NORMAL_COND`` (checked from the eigenvalues of ``J^T J``) no singular
    value is cut by the pseudo-inverse's cut-off, so both give the same step to rounding.
    """
    e = s - s_target
    if J.shape[0] >= J.shape[1] and np.isfinite(e).all() and np.isfinite(J).all():
        A = J.T @ J
        ev, V = np.linalg.eigh(A)
        if ev[0] > ev[-1] / _NORMAL_COND**2:
            dq = (V @ ((V.T @ (J.T @ e)) / ev)) * -gain
            peak = float(np.abs(dq).max())
            if peak > max_step:
                dq *= max_step / peak
            return dq
    return uvs_step_unchecked(J, s, s_target, gain, max_step)


def _image_step_scale(motion: Array, m: int, max_image_step: float) -> float:
    """Scale (<= 1) of a step whose predicted feature motion is ``motion`` (M + sum M_k,).

    Target points move at most ``max_image_step`` and relative to every obstacle vertex at
    most ``2 max_image_step``: an occlusion margin depends on the relative motion only, and
    bounding that instead of the obstacle's own motion keeps steps long when the obstacle's
    image moves with the target's.
    """
    pts = motion.reshape(-1, 2)
    target = pts[: m // 2]
    peak = float(np.sqrt(np.einsum("ij,ij->i", target, target)).max())
    scale = max_image_step / peak if peak > max_image_step else 1.0
    obstacle = pts[m // 2 :]
    obstacle = obstacle[np.isfinite(obstacle).all(axis=1)]
    if obstacle.shape[0]:
        rel = (target[:, None, :] - obstacle[None, :, :]).reshape(-1, 2)
        peak_rel = float(np.sqrt(np.einsum("ij,ij->i", rel, rel)).max())
        if peak_rel * scale > 2.0 * max_image_step:
            scale = 2.0 * max_image_step / peak_rel
    return scale


def _length(space: VisualMotorSpace, states: Sequence[State], key_scale: float) -> float:
    """Visual-motor length of a chain of states (pixels), the shortcut's objective."""
    M = space.predictor.n_features
    if len(states) < 2:
        return 0.0
    s = np.array([st.f[:M] for st in states])
    q = np.array([st.q for st in states])
    ds = np.diff(s, axis=0)
    dq = np.diff(q, axis=0) * key_scale
    return float(np.sqrt(np.einsum("ij,ij->i", ds, ds) + np.einsum("ij,ij->i", dq, dq)).sum())


@dataclass
class SearchOutcome:
    """What a search found: its status, the path of states and the trees, with timings."""

    status: str
    path: list[State]
    trees: list[tuple[SearchTree, str]]
    iterations: int
    raw_waypoints: int
    search_time: float
    shortcut_time: float


def search(
    space: VisualMotorSpace,
    q_start: Array,
    q_goal: Array,
    settings: UVSPlannerSettings,
    rng: np.random.Generator,
    should_stop: Callable[[], bool],
    bidirectional: bool,
    goal_tree: tuple[Array, IntArray] | None = None,
) -> SearchOutcome:
    """Algorithm 5 (bidirectional, with swap) or a goal-biased single-tree RRT, then shortcuts.

    ``goal_tree``: the joints (n, N) and parents (n,) of a goal tree grown before to the same
    goal (its root ``q_goal`` exactly), e.g. by the last re-plan; the bidirectional search
    starts from what of it is still valid (:func:`regrown`) instead of the goal alone."""
    t0 = time.perf_counter()

    def done(status: str, trees: list[tuple[SearchTree, str]], it: int,
             path: list[State] | None = None) -> SearchOutcome:
        return SearchOutcome(status, path or [], trees, it, len(path or []),
                        time.perf_counter() - t0, 0.0)

    start = space.state(q_start)
    if start is None:
        return done("invalid_start", [], 0)
    goal = space.state(q_goal)
    if goal is None:
        return done("invalid_goal", [], 0)

    M, N = space.predictor.n_features, space.n_joints
    c = float(np.linalg.norm(start.J[:M]) / np.sqrt(N))
    if settings.metric == "visual_motor":
        def key(q: Array, s: Array) -> Array:
            return np.concatenate([s, c * q])
    elif settings.metric == "joint":
        def key(q: Array, s: Array) -> Array:
            return q
    else:
        def key(q: Array, s: Array) -> Array:
            return s

    t_start = SearchTree(start, key, M)
    trees: list[tuple[SearchTree, str]] = [(t_start, "start")]
    if bidirectional:
        trees.append((regrown(space, goal, key, goal_tree), "goal"))
    draw = space.free_sampler(rng)

    def extend(tree: SearchTree, s_target: Array, q_target: Array) -> tuple[str, int]:
        near = tree.nearest(q_target, s_target)
        outcome, states = _walk(space, tree.state(near), s_target, q_target, settings,
                                settings.extend_steps)
        last = near
        for st in states:
            last = tree.add(st, last)
        return outcome, last if states or outcome == REACHED else -1

    ta, tb = trees[0][0], trees[-1][0]
    for it in range(1, settings.max_iterations + 1):
        if should_stop():
            return done("timeout", trees, it - 1)
        if not bidirectional and rng.random() < settings.goal_bias:
            p = None
        else:
            p = draw()
            if p is None:
                logger.info("every stored sample is occupied: nothing to plan through")
                return done("failure", trees, it)
        if bidirectional:
            _, new_a = extend(ta, *space.predictor.robust_target(p))
            if new_a >= 0:
                outcome, new_b = extend(tb, ta.f[new_a, :M], ta.q[new_a])
                if outcome == REACHED:
                    a_nodes, b_nodes = ta.branch(new_a), tb.branch(new_b)
                    if ta is t_start:
                        path = [ta.state(i) for i in a_nodes] + [
                            tb.state(i) for i in reversed(b_nodes)
                        ]
                    else:
                        path = [tb.state(i) for i in b_nodes] + [
                            ta.state(i) for i in reversed(a_nodes)
                        ]
                    return _finish(space, path, trees, it, settings, rng, should_stop, t0, c)
            ta, tb = tb, ta
        else:
            if p is None:
                s_t, q_t = goal.f[:M], goal.q
            else:
                s_t, q_t = space.predictor.robust_target(p)
            outcome, new = extend(t_start, s_t, q_t)
            if new >= 0:
                e = (t_start.f[new, :M] - goal.f[:M]).reshape(-1, 2)
                close = float(np.sqrt(np.einsum("ij,ij->i", e, e)).max()) <= settings.epsilon
                if close and float(np.max(np.abs(t_start.q[new] - goal.q))) <= settings.max_step:
                    path = [t_start.state(i) for i in t_start.branch(new)] + [goal]
                    return _finish(space, path, trees, it, settings, rng, should_stop, t0, c)
    return done("failure", trees, settings.max_iterations)


def regrown(space: VisualMotorSpace, root: State, key: Callable[[Array, Array], Array],
            tree: tuple[Array, IntArray] | None, max_nodes: int = _REUSED_NODES) -> SearchTree:
    """A search tree at ``root`` with the nodes of an earlier tree (joints (n, N), parents
    (n,), parents before children, its root ``root.q``) that are valid in ``space`` now, and
    whose ancestors all are: every node predicted again and checked in one batch (the first
    ``max_nodes`` only). Its edges are walk steps between checked states, as those of a tree
    grown now. A tree with another root gives the root alone."""
    out = SearchTree(root, key, space.predictor.n_features)
    if tree is None:
        return out
    q, parent = np.asarray(tree[0], float)[:max_nodes], np.asarray(tree[1])[:max_nodes]
    if len(q) < 2 or parent[0] != -1 or not np.array_equal(q[0], root.q):
        return out
    f, J, valid = space.states_batch(q[1:])
    index = np.full(len(q), -1, dtype=np.intp)
    index[0] = 0
    for i in range(1, len(q)):
        p = int(parent[i])
        if valid[i - 1] and 0 <= p < i and index[p] >= 0:
            index[i] = out.add(State(q[i], f[i - 1], J[i - 1]), int(index[p]))
    return out


def _finish(
    space: VisualMotorSpace,
    path: list[State],
    trees: list[tuple[SearchTree, str]],
    iterations: int,
    settings: UVSPlannerSettings,
    rng: np.random.Generator,
    should_stop: Callable[[], bool],
    t0: float,
    key_scale: float,
) -> SearchOutcome:
    t_search = time.perf_counter() - t0
    raw = len(path)
    if settings.shortcut and settings.shortcut_attempts:
        path = _shortcut(space, path, settings, rng, should_stop, key_scale)
    return SearchOutcome("exact_solution", path, trees, iterations, raw, t_search,
                    time.perf_counter() - t0 - t_search)


def _shortcut(
    space: VisualMotorSpace,
    path: list[State],
    settings: UVSPlannerSettings,
    rng: np.random.Generator,
    should_stop: Callable[[], bool],
    key_scale: float,
) -> list[State]:
    """Random shortcuts, each a checked straight joint-space segment from waypoint i to j.

    The segment's states are predicted in one batch (:func:`_segment`) and kept only when the
    chain through them is shorter in the visual-motor metric and every one of them is free.
    """
    for _ in range(settings.shortcut_attempts):
        if len(path) < 3 or should_stop():
            break
        i, j = sorted(int(x) for x in rng.choice(len(path), size=2, replace=False))
        if j - i < 2:
            continue
        old_length = _length(space, path[i : j + 1], key_scale)
        if _length(space, [path[i], path[j]], key_scale) >= old_length:
            continue  # no chain between them is shorter than the straight line's ends
        states = _segment(space, path[i], path[j], settings, _SEGMENT_GROWTH * (j - i))
        if states is None:
            continue
        if _length(space, [path[i], *states, path[j]], key_scale) >= old_length:
            continue
        if states and not space.free_batch(np.array([st.q for st in states]),
                                           np.array([st.f for st in states])).all():
            continue
        path = path[: i + 1] + states + path[j:]
    return path


def _segment(
    space: VisualMotorSpace, a: State, b: State, settings: UVSPlannerSettings, max_states: float,
) -> list[State] | None:
    """The states strictly between ``a`` and ``b`` on the straight joint-space segment.

    Dense enough for the walk's step bounds (every joint at most ``max_step`` per step, every
    predicted target point at most ``max_image_step``, relative to every obstacle vertex at
    most ``2 max_image_step``), predicted in one batch; refined while a bound is exceeded.
    None when a state cannot be predicted or the bounds need more than ``max_states`` states.
    The states are not checked.
    """
    M = space.predictor.n_features
    dq = b.q - a.q
    ratio = max(float(np.abs(dq).max()) / settings.max_step,
                _motion_ratio(b.f - a.f, M, settings.max_image_step))
    n = max(1, int(np.ceil(ratio)))
    for _ in range(_SEGMENT_REFINE):
        if n - 1 > max_states:
            return None
        t = np.arange(1, n)[:, None] / n
        q = a.q + t * dq
        f, J, ok = space.predictor.predict_batch_unchecked(q)
        if not ok.all():
            return None
        chain = np.vstack([a.f, f, b.f])
        ratio = _motion_ratio(np.diff(chain, axis=0), M, settings.max_image_step)
        if ratio <= 1.0 + 1e-9:
            return [State(q[k], f[k], J[k]) for k in range(n - 1)]
        n = int(np.ceil(n * ratio * 1.05))
    return None


def _motion_ratio(motion: Array, m: int, max_image_step: float) -> float:
    """How many times the largest of the feature motions (B, M + sum M_k) (or (M + sum M_k,))
    exceeds the step bounds: the largest 1 / :func:`_image_step_scale` (at least 1)."""
    pts = np.atleast_2d(motion).reshape(np.atleast_2d(motion).shape[0], -1, 2)
    target = pts[:, : m // 2]
    ratio = float(np.sqrt(np.einsum("bij,bij->bi", target, target)).max()) / max_image_step
    obstacle = pts[:, m // 2 :]
    if obstacle.shape[1]:
        rel = target[:, :, None, :] - obstacle[:, None, :, :]
        with np.errstate(invalid="ignore"):
            peak = np.sqrt(np.einsum("bijk,bijk->bij", rel, rel))
        peak = peak[np.isfinite(peak)]
        if peak.size:
            ratio = max(ratio, float(peak.max()) / (2.0 * max_image_step))
    return max(ratio, 1.0) if np.isfinite(ratio) else np.inf
