"""The planning space: predicted features at any q and the JLIM / FOV / VOV checks."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array, check_positive
from uvsopt.constraints import Violations, signed_distances_batch, violations
from uvsopt.errors import InputError, InputTypeError
from uvsopt.memory import VisualMotorDatabase
from uvsopt.planning.predictor import FeaturePredictor, Prediction
from uvsopt.planning.settings import UVSPlannerSettings, check_settings
from uvsopt.problem import VisualMotorProblem

__all__ = ["BatchCheck", "State", "StateCheck", "VisualMotorSpace"]

Array = NDArray[np.float64]
IntArray = NDArray[np.intp]
#: Checks of many states at once: ``(q (B, N), s_target (B, M)) -> bool (B,)`` (True: free).
BatchCheck = Callable[[Array, Array], NDArray[np.bool_]]

# Samples drawn (and estimated in one batch) per refill of the random-state queue.
_DRAW_BATCH = 32


class State(NamedTuple):
    """A visual-motor state: joints (N,), all features (M + sum M_k,), all Jacobians."""

    q: Array
    f: Array
    J: Array


@dataclass(frozen=True)
class StateCheck:
    """Whether a joint vector is a valid (free) planning state, and why not.

    Attributes
    ----------
    valid : bool
    reason : str
        ``"free"``, ``"outside"`` (beyond the exploration radius), ``"no_estimate"``,
        ``"untracked"`` (a predicted target feature is undefined), ``"jlim"``, ``"fov"``,
        ``"vov"`` (the first violated, in this order), ``"new"`` (a check of
        :attr:`VisualMotorSpace.extra_checks` failed: an obstacle with no memory). An
        obstacle with an undefined predicted vertex (out of view wherever the memory looked) is
        not checked, as in
        :func:`uvsopt.constraints.violations`, when its known vertices all lie outside the
        image (grown by ``zeta_vov``); otherwise the state is ``"untracked"``.
    prediction : Prediction
    violations : Violations or None
        None when nothing could be predicted.
    """

    valid: bool
    reason: str
    prediction: Prediction
    violations: Violations | None


class VisualMotorSpace:
    """The planning space: predicted features at any q and the JLIM / FOV / VOV checks.

    Parameters
    ----------
    predictor : FeaturePredictor
    q_lower, q_upper : array_like, shape (N,)
        Joint limits (radians).
    image_size : array_like, shape (2,)
        ``(width, height)`` in pixels.
    zeta_fov, zeta_vov : float
        Safety distances (pixels).
    joint_margin : float
        Joint limits shrunk by this for JLIM (radians).
    """

    def __init__(
        self,
        predictor: FeaturePredictor,
        q_lower: Any,
        q_upper: Any,
        image_size: Any,
        *,
        zeta_fov: float = 10.0,
        zeta_vov: float = 10.0,
        joint_margin: float = 0.05,
    ) -> None:
        if not isinstance(predictor, FeaturePredictor):
            raise InputTypeError(
                f"predictor must be a FeaturePredictor, got {type(predictor).__name__}"
            )
        N = predictor.n_joints
        self.predictor = predictor
        self.q_lower = as_array(q_lower, "q_lower", shape=(N,), copy=True)
        self.q_upper = as_array(q_upper, "q_upper", shape=(N,), copy=True)
        if not (self.q_lower < self.q_upper).all():
            raise InputError(
                f"q_lower must be < q_upper for every joint, got {self.q_lower.tolist()} and "
                f"{self.q_upper.tolist()}"
            )
        size = as_array(image_size, "image_size", shape=(2,))
        if (size <= 0).any():
            raise InputError(f"image_size must be (width, height) > 0 pixels, got {size.tolist()}")
        self.image_size = (float(size[0]), float(size[1]))
        self.zeta_fov = float(check_positive(zeta_fov, "zeta_fov", allow_zero=True))
        self.zeta_vov = float(check_positive(zeta_vov, "zeta_vov", allow_zero=True))
        self.joint_margin = float(check_positive(joint_margin, "joint_margin", allow_zero=True))
        if not (2 * self.joint_margin < self.q_upper - self.q_lower).all():
            raise InputError(
                f"joint_margin must be less than half of every joint's range, got "
                f"{self.joint_margin!r}"
            )
        # Free/occupied label of every stored sample: -1 unknown, 0 free, 1 occupied; the
        # memory's own verdict (shared by the spaces :meth:`with_checks` makes: it does not
        # depend on their further checks), then the verdict with those checks.
        self._memory_label = np.full(predictor.n_samples, -1, dtype=np.int8)
        self._label = self._memory_label
        #: Further checks ``(q, s_target) -> bool`` (True: free) of obstacles with no memory,
        #: e.g. one that appeared during a run (:meth:`with_checks`); failing one is ``"new"``.
        self.extra_checks: tuple[Callable[[Array, Array], bool], ...] = ()
        #: The same checks of many states at once (see :meth:`with_checks`), or None.
        self.extra_batch: BatchCheck | None = None
        #: The stored samples :meth:`free_sampler` draws from (None: all; see
        #: :meth:`sampling_only`).
        self.sample_pool: IntArray | None = None

    def with_checks(self, checks: Sequence[Callable[[Array, Array], bool]],
                    batch: BatchCheck | None = None) -> VisualMotorSpace:
        """The same space (its predictor, cached estimates and the memory's verdicts on the
        stored samples shared) with further checks.

        Parameters
        ----------
        checks : sequence of callables ``(q (N,), s (M,)) -> bool``
            Each says whether the predicted target image ``s`` at ``q`` is free of an obstacle
            the memories do not hold (True: free).
        batch : callable ``(q (B, N), s (B, M)) -> bool (B,)``, optional
            All of ``checks`` of ``B`` states at once, the same verdicts (row ``b`` is True
            exactly when every check passes at ``(q[b], s[b])``): the batched checks
            (:meth:`free_batch`, the sample labels) use it instead of calling ``checks`` one
            state at a time.
        """
        if batch is not None and not callable(batch):
            raise InputTypeError(f"batch must be a callable or None, got {type(batch).__name__}")
        out = VisualMotorSpace(self.predictor, self.q_lower, self.q_upper, self.image_size,
                               zeta_fov=self.zeta_fov, zeta_vov=self.zeta_vov,
                               joint_margin=self.joint_margin)
        out._memory_label = self._memory_label
        out.extra_checks = tuple(checks)
        out.extra_batch = batch if out.extra_checks else None
        out._label = (np.full(self.predictor.n_samples, -1, dtype=np.int8) if out.extra_checks
                      else out._memory_label)
        return out

    def sampling_only(self, samples: Any) -> VisualMotorSpace:
        """The same space (predictor, checks and sample labels shared) whose
        :meth:`free_sampler` draws only among the stored samples ``samples`` (a local search:
        its trees grow toward those samples alone, and it fails at once when none is free).

        Parameters
        ----------
        samples : array_like of int, shape (K,)
            Sample indices, K >= 1.
        """
        idx = np.unique(np.asarray(samples, dtype=np.intp).reshape(-1))
        P = self.predictor.n_samples
        if idx.size == 0 or idx[0] < 0 or idx[-1] >= P:
            raise InputError(f"samples must be 1 or more indices in [0, {P}), got "
                             f"{idx.size} in [{idx.min() if idx.size else None}, "
                             f"{idx.max() if idx.size else None}]")
        out = VisualMotorSpace(self.predictor, self.q_lower, self.q_upper, self.image_size,
                               zeta_fov=self.zeta_fov, zeta_vov=self.zeta_vov,
                               joint_margin=self.joint_margin)
        out._memory_label, out._label = self._memory_label, self._label
        out.extra_checks, out.extra_batch = self.extra_checks, self.extra_batch
        out.sample_pool = idx
        return out

    def _extra_free(self, q: Array, s: Array) -> bool:
        return all(check(q, s) for check in self.extra_checks)

    def _extra_free_batch(self, q: Array, s: Array) -> NDArray[np.bool_]:
        """:attr:`extra_checks` of ``B`` states (q (B, N), target images s (B, M))."""
        if not self.extra_checks or len(q) == 0:
            return np.ones(len(q), dtype=bool)
        if self.extra_batch is not None:
            return np.asarray(self.extra_batch(q, s), dtype=bool).reshape(len(q))
        return np.array([self._extra_free(q[b], s[b]) for b in range(len(q))], dtype=bool)

    @classmethod
    def from_databases(
        cls,
        target_db: VisualMotorDatabase,
        obstacle_dbs: Sequence[VisualMotorDatabase],
        q_lower: Any,
        q_upper: Any,
        image_size: Any,
        settings: UVSPlannerSettings | None = None,
    ) -> VisualMotorSpace:
        """Build the predictor and the space with the settings' k, estimator, radius and margins
        (:meth:`from_problem` of the problem these make)."""
        settings = check_settings(settings)
        problem = VisualMotorProblem(target_db, obstacle_dbs, q_lower, q_upper, image_size,
                                     zeta_fov=settings.zeta_fov, zeta_vov=settings.zeta_vov,
                                     joint_margin=settings.joint_margin)
        return cls.from_problem(problem, settings)

    @classmethod
    def from_problem(
        cls, problem: VisualMotorProblem, settings: UVSPlannerSettings | None = None
    ) -> VisualMotorSpace:
        """Build the predictor and the space for a problem: its memories, limits, image and
        margins, with the settings' k, estimator, transfer and exploration radius."""
        if not isinstance(problem, VisualMotorProblem):
            raise InputTypeError(
                f"problem must be a VisualMotorProblem, got {type(problem).__name__}"
            )
        settings = check_settings(settings)
        predictor = FeaturePredictor(
            problem.target_db, problem.obstacle_dbs, k=settings.k, estimator=settings.estimator,
            n_transfer=settings.n_transfer, exploration_radius=settings.exploration_radius,
            curvature=settings.curvature,
        )
        return cls(
            predictor, problem.q_lower, problem.q_upper, problem.image_size,
            zeta_fov=problem.zeta_fov, zeta_vov=problem.zeta_vov,
            joint_margin=problem.joint_margin,
        )

    @property
    def n_joints(self) -> int:
        """N."""
        return self.predictor.n_joints

    # -------------------------------------------------------------- checks

    def _violations(self, q: Array, f: Array) -> Violations:
        s, obstacles = self.predictor.split(f)
        return violations(
            s, obstacles, self.image_size, self.zeta_fov, self.zeta_vov,
            q=q, lower=self.q_lower, upper=self.q_upper, joint_margin=self.joint_margin,
        )

    def _partly_seen(self, obstacles: Sequence[Array]) -> bool:
        """Whether an obstacle has an unknown vertex while a known one is near the image.

        An obstacle the memory cannot fully predict at q was out of view around q in the
        readings; violations() leaves it unchecked. That is safe only when what is known of it
        lies outside the image (grown by zeta_vov): otherwise part of it may be in view and
        its occlusion cannot be checked.
        """
        w, h, z = self.image_size[0], self.image_size[1], self.zeta_vov
        for s_o in obstacles:
            uv = s_o.reshape(-1, 2)
            known = np.isfinite(uv).all(axis=1)
            if known.all():
                continue
            u, v = uv[known, 0], uv[known, 1]
            if ((u > -z) & (u < w + z) & (v > -z) & (v < h + z)).any():
                return True
        return False

    def _reason(self, v: Violations, obstacles: Sequence[Array],
                untracked_ok: bool = False) -> str:
        if v.n_untracked and not untracked_ok:
            return "untracked"
        if v.n_untracked_obstacles and self._partly_seen(obstacles):
            return "untracked"
        if v.jlim:
            return "jlim"
        if v.fov:
            return "fov"
        if v.vov:
            return "vov"
        return "free"

    def free_batch(self, q: Array, f: Array) -> NDArray[np.bool_]:
        """Whether each of ``B`` predicted states is free, at once (the planner's hot path).

        Parameters
        ----------
        q : ndarray, shape (B, N)
            Joint vectors (float64, unchecked).
        f : ndarray, shape (B, M + sum M_k)
            Their predicted features, target then obstacles.

        Returns
        -------
        ndarray of bool, shape (B,)
            ``free_batch(q, f)[b]`` is ``check``'s verdict on ``(q[b], f[b])``: the same
            constraints and margins as :func:`uvsopt.constraints.violations`, batched, and
            the :attr:`extra_checks` (of the states that pass the others).
        """
        bad = self._bad_batch(q, f, partly_seen=True)
        if self.extra_checks:
            rows = np.flatnonzero(~bad)
            bad[rows] = ~self._extra_free_batch(q[rows], f[rows, : self.predictor.n_features])
        return ~bad

    def _bad_batch(self, q: Array, f: Array, partly_seen: bool) -> NDArray[np.bool_]:
        """JLIM, FOV and VOV violations of ``B`` states (``Violations.any``, batched), a lost
        target point, and with ``partly_seen`` an obstacle partly seen (see _partly_seen)."""
        m = self.predictor.n_features
        w, h = self.image_size
        s = f[:, :m]
        u, v = s[:, 0::2], s[:, 1::2]
        bad = np.isnan(u).any(axis=1)
        zf = self.zeta_fov
        bad |= (u < zf).any(axis=1) | (w - u < zf).any(axis=1)
        bad |= (v < zf).any(axis=1) | (h - v < zf).any(axis=1)
        bad |= ((q - (self.q_lower + self.joint_margin)) < 0.0).any(axis=1)
        bad |= (((self.q_upper - self.joint_margin) - q) < 0.0).any(axis=1)
        points = s.reshape(s.shape[0], m // 2, 2)
        z = self.zeta_vov
        bounds = self.predictor.obstacle_bounds
        for a, b in zip(bounds[:-1], bounds[1:], strict=True):
            uv = f[:, a:b].reshape(f.shape[0], (b - a) // 2, 2)
            known = np.isfinite(uv).all(axis=2)
            full = known.all(axis=1)
            rows = np.flatnonzero(full & ~bad)
            if rows.size:
                d = signed_distances_batch(points[rows], uv[rows])
                bad[rows] |= (d < z).any(axis=1)
            part = ~full
            if partly_seen and part.any():
                uu, vv = uv[..., 0], uv[..., 1]
                with np.errstate(invalid="ignore"):
                    near = known & (uu > -z) & (uu < w + z) & (vv > -z) & (vv < h + z)
                bad |= part & near.any(axis=1)
        return bad

    def state(self, q: Array) -> State | None:
        """The valid state at a float64 ``q`` (N,), or None (the planner's hot path: no checks)."""
        out, _, _ = self.predictor.predict_unchecked(q)
        if out is None:
            return None
        f, J = out
        if not self.free_batch(q[None], f[None])[0]:
            return None
        return State(q, f, J)

    def states_batch(self, q: Array) -> tuple[Array, Array, NDArray[np.bool_]]:
        """:meth:`state` of ``B`` float64 joint vectors ``q`` (B, N) at once (unchecked).

        Returns
        -------
        f : ndarray, shape (B, M + sum M_k)
            The predicted features (NaN rows where nothing is predicted).
        J : ndarray, shape (B, M + sum M_k, N)
        valid : ndarray of bool, shape (B,)
            ``valid[b]`` is whether ``state(q[b])`` is not None: the prediction made (the
            same, :meth:`FeaturePredictor.predict_rows_unchecked`) and the checks of
            :meth:`free_batch` passed.
        """
        f, J, ok = self.predictor.predict_rows_unchecked(q)
        rows = np.flatnonzero(ok)
        if rows.size:
            ok[rows] = self.free_batch(q[rows], f[rows])
        return f, J, ok

    def check(self, q: Any) -> StateCheck:
        """Whether ``q`` (N,) is a free state, with the prediction and the violations."""
        pred = self.predictor.predict(q)
        if not pred.ok:
            return StateCheck(False, pred.status, pred, None)
        f = np.concatenate([pred.s, *pred.s_obstacles])
        v = self._violations(pred.q, f)
        reason = self._reason(v, pred.s_obstacles)
        if reason == "free" and self.extra_checks and not self._extra_free(pred.q, pred.s):
            reason = "new"
        return StateCheck(reason == "free", reason, pred, v)

    def is_valid(self, q: Any) -> bool:
        """Whether ``q`` (N,) is a free state (the OMPL state validity check)."""
        q = as_array(q, "q", shape=(self.n_joints,))
        return self.state(q) is not None

    def check_image(self, s: Any, q: Any) -> StateCheck:
        """Check a target image ``s`` (M,) (e.g. the goal image) with the obstacles predicted at q.

        Untracked (NaN) points of ``s`` are not checked (a goal image may miss a point).
        """
        pred = self.predictor.predict(q)
        if not pred.ok:
            return StateCheck(False, pred.status, pred, None)
        s = as_array(s, "s", shape=(self.predictor.n_features,), allow_nan=True)
        v = violations(
            s, pred.s_obstacles, self.image_size, self.zeta_fov, self.zeta_vov,
            q=pred.q, lower=self.q_lower, upper=self.q_upper, joint_margin=self.joint_margin,
        )
        reason = self._reason(v, pred.s_obstacles, untracked_ok=True)
        if reason == "free" and self.extra_checks and not self._extra_free(pred.q, s):
            reason = "new"
        return StateCheck(reason == "free", reason, pred, v)

    # -------------------------------------------------------------- free / occupied samples

    def _label_samples(self, idx: IntArray) -> None:
        """Label samples occupied when their reading lost a target point, their reading or its
        robust version violates a constraint, or the robust fit of their target failed (the
        memory's verdict, kept for every space sharing it), or, with :attr:`extra_checks`,
        their robust version fails one of those."""
        if self.extra_checks and self._label is self._memory_label:
            # Further checks set on this space itself: its own labels from now on.
            self._label = np.full(self.predictor.n_samples, -1, dtype=np.int8)
        todo = idx[self._label[idx] < 0]
        if todo.size == 0:
            return
        todo = np.unique(todo)
        pred = self.predictor
        m = pred.n_features
        fresh = todo[self._memory_label[todo] < 0]
        if fresh.size:
            s_rob, _, ok = pred.sample_estimates(fresh)
            raw = pred.readings[fresh]
            q = pred.q[fresh]
            # The reading: any violation; its robust version: the planner's verdict.
            occupied = ~ok | np.isnan(raw[:, :m]).any(axis=1)
            occupied |= self._bad_batch(q, raw, partly_seen=False)
            rows = np.flatnonzero(~occupied)
            if rows.size:
                occupied[rows] |= self._bad_batch(q[rows], s_rob[rows], partly_seen=True)
            self._memory_label[fresh] = occupied.astype(np.int8)
        if self._label is self._memory_label:
            return
        occupied = self._memory_label[todo] == 1
        if not self.extra_checks:
            self._label[todo] = occupied.astype(np.int8)
            return
        rows = np.flatnonzero(~occupied)
        if rows.size:
            s_rob, _, _ = pred.sample_estimates(todo[rows])
            occupied[rows] = ~self._extra_free_batch(pred.q[todo[rows]], s_rob[:, :m])
        self._label[todo] = occupied.astype(np.int8)

    def occupied(self, idx: Any = None) -> NDArray[np.bool_]:
        """Occupied labels of stored samples (all when ``idx`` is None), labelling as needed.

        Returns
        -------
        ndarray of bool, shape (P,) or (len(idx),)
        """
        P = self.predictor.n_samples
        rows = np.arange(P) if idx is None else np.asarray(idx, dtype=np.intp).reshape(-1)
        if rows.size and (rows.min() < 0 or rows.max() >= P):
            raise InputError(f"idx must lie in [0, {P}), got [{rows.min()}, {rows.max()}]")
        for start in range(0, rows.size, 512):
            self._label_samples(rows[start : start + 512])
        return self._label[rows] == 1

    def free_sampler(self, rng: np.random.Generator) -> Callable[[], int | None]:
        """RANDOMSTATE: a function that draws a free sample's index (None when none is left),
        among :attr:`sample_pool` when it is set."""
        P = self.predictor.n_samples
        pool = self.sample_pool
        queue: list[int] = []

        def draw() -> int | None:
            while not queue:
                labels = self._label if pool is None else self._label[pool]
                if (labels >= 0).all() and not (labels == 0).any():
                    return None
                if pool is None:
                    cand = rng.integers(P, size=_DRAW_BATCH)
                else:
                    cand = pool[rng.integers(pool.size, size=_DRAW_BATCH)]
                self._label_samples(cand)
                queue.extend(int(p) for p in cand[self._label[cand] == 0][::-1])
            return queue.pop()

        return draw
