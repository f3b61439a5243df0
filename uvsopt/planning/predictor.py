"""Features and Jacobians at any joint vector, predicted from the stored readings alone.

At a stored sample ``p`` the robust local fit of its K nearest neighbours (point-wise, with
outlier replacement) gives a Jacobian ``J_p`` and robust features ``s~_p``; target and obstacle
features share q, so one fit serves them all, computed the first time a sample is needed and
cached. At any q the features are a first-order transfer ``s_p + J_p (q - q_p)`` from the
``n_transfer`` nearest samples, blended with modified-Shepard weights ``((R - d_p) / (R d_p))^2``
(R = distance to the next-nearest sample): continuous in q and exact at the samples. Farther
than the exploration radius from every stored q, nothing is predicted.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from uvsopt._validation import as_array, check_choice, check_positive
from uvsopt.errors import InputError, InputTypeError
from uvsopt.estimation.mestimators import ESTIMATORS
from uvsopt.estimation.outliers import local_estimate_batch
from uvsopt.estimation.refit import CURVATURE
from uvsopt.memory import VisualMotorDatabase

__all__ = ["FeaturePredictor", "Prediction", "check_databases"]

logger = logging.getLogger(__name__)

Array = NDArray[np.float64]
IntArray = NDArray[np.intp]

# Fraction of the K-neighbourhood radius beyond which prediction counts as extrapolation. The
# local fits are made over that radius; it is also 1.6-1.9 times the largest hole among
# uniform samples ((K / log P)^(1/N) for K = 20-100, P = 600-3000, N = 2-4), where half of it
# refused predictions inside holes of the explored region.
_RADIUS_FRACTION = 1.0
# Samples used to measure the K-neighbourhood radius (evenly spaced, so no randomness).
_RADIUS_PROBES = 256
# Nearest samples fitted together when a prediction needs a sample not yet fitted.
_PREFETCH = 16
# Steps ahead of a walk whose blended samples are fitted with the current one's.
_PREFETCH_STEPS = 12
# Samples around the last k-d tree query kept for the next queries nearby (a walk's steps).
_NEAR_CACHE = 32


@dataclass(frozen=True)
class Prediction:
    """Features predicted at one joint vector from the databases.

    Attributes
    ----------
    q : ndarray, shape (N,)
    s : ndarray, shape (M,)
        Target features (pixels).
    J : ndarray, shape (M, N)
        Target Jacobian.
    s_obstacles : tuple of ndarray, each shape (M_k,)
        Each obstacle's features; NaN for a point the memory never tracked near q (out of
        view).
    J_obstacles : tuple of ndarray, each shape (M_k, N)
    nearest_distance : float
        Distance (radians) from q to the nearest stored joint vector.
    status : str
        ``"ok"``, ``"outside"`` (beyond the exploration radius: nothing is predicted) or
        ``"no_estimate"`` (the robust fits of the nearest samples failed).
    """

    q: Array
    s: Array
    J: Array
    s_obstacles: tuple[Array, ...]
    J_obstacles: tuple[Array, ...]
    nearest_distance: float
    status: str

    @property
    def ok(self) -> bool:
        """Whether the prediction is usable."""
        return self.status == "ok"


def check_databases(
    target_db: Any, obstacle_dbs: Sequence[Any]
) -> tuple[VisualMotorDatabase, list[VisualMotorDatabase]]:
    """The target database and a list of obstacle databases aligned on q with it, or an error."""
    if not isinstance(target_db, VisualMotorDatabase):
        raise InputTypeError(
            f"target_db must be a VisualMotorDatabase, got {type(target_db).__name__}"
        )
    if isinstance(obstacle_dbs, VisualMotorDatabase):
        raise InputTypeError("obstacle_dbs must be a sequence of databases; wrap one in a list")
    obstacles = list(obstacle_dbs)
    for i, db in enumerate(obstacles):
        if not isinstance(db, VisualMotorDatabase):
            raise InputTypeError(
                f"obstacle_dbs[{i}] must be a VisualMotorDatabase, got {type(db).__name__}"
            )
        if db.n_joints != target_db.n_joints or len(db) != len(target_db) or not np.array_equal(
            db.q, target_db.q
        ):
            raise InputError(
                f"obstacle_dbs[{i}] must be aligned on q with target_db (the same joint "
                f"readings in the same order, docs/method.md section 2), got {len(db)} samples of "
                f"{db.n_joints} joints against {len(target_db)} of {target_db.n_joints}; build "
                "both from the same readings"
            )
        if db.n_features < 4:
            raise InputError(
                f"obstacle_dbs[{i}] must hold at least 2 image points (a line), got "
                f"{db.n_features} features"
            )
    if target_db.n_features % 2:
        raise InputError(
            f"target_db must hold [u1, v1, u2, v2, ...] (an even number of features), got "
            f"{target_db.n_features}"
        )
    if len(target_db) < 2:
        raise InputError(f"target_db must hold at least 2 samples, got {len(target_db)}")
    return target_db, obstacles


class FeaturePredictor:
    """Target and obstacle features at any joint vector, predicted from the databases alone.

    A snapshot of the databases when it is built: samples added later are not seen (build a
    new predictor after the memory grew).

    The batched robust fit's last bits depend on which samples share a batch, so a predictor
    whose cache was filled by other queries first predicts the same to rounding (about 1e-12
    px), not to the bit; a fresh predictor given the same queries repeats them exactly.

    Parameters
    ----------
    target_db : VisualMotorDatabase
        D_T: joint readings (P, N) and target features (P, M).
    obstacle_dbs : sequence of VisualMotorDatabase
        One per obstacle, aligned on q with ``target_db`` (same readings, same order).
    k : int
        Neighbours of each per-sample robust estimate.
    estimator : str
        M-estimator of the robust fits.
    n_transfer : int
        Nearest samples blended by the first-order transfer.
    exploration_radius : float or None
        Refusal distance (radians); None: the median K-neighbourhood radius.
    curvature : {"none", "refit"}
        The per-sample fits' curvature refit (:func:`~uvsopt.estimation.outliers.
        local_estimate`): ``"refit"`` refits each fit's inliers at second order where
        leave-one-out error prefers it, so a sample's outlier labels, replacements and
        Jacobian rows account for a curved neighbourhood; ``"none"`` (default): first order.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> Q = rng.uniform(-1, 1, (400, 2))
    >>> A = np.array([[100.0, 20.0], [-30.0, 90.0]])
    >>> db = VisualMotorDatabase(2, 2)
    >>> db.extend(Q, 300 + Q @ A.T)
    400
    >>> pred = FeaturePredictor(db, k=20).predict([0.1, -0.2])
    >>> pred.s.round(6).tolist(), pred.J.round(6).tolist()
    ([306.0, 279.0], [[100.0, 20.0], [-30.0, 90.0]])
    """

    def __init__(
        self,
        target_db: VisualMotorDatabase,
        obstacle_dbs: Sequence[VisualMotorDatabase] = (),
        *,
        k: int = 100,
        estimator: str = "gm",
        n_transfer: int = 4,
        exploration_radius: float | None = None,
        curvature: str = "none",
    ) -> None:
        target_db, obstacles = check_databases(target_db, obstacle_dbs)
        check_choice(curvature, "curvature", CURVATURE)
        check_positive(k, "k", integer=True)
        check_choice(estimator, "estimator", sorted(ESTIMATORS))
        check_positive(n_transfer, "n_transfer", integer=True)
        if exploration_radius is not None:
            check_positive(exploration_radius, "exploration_radius")
        self._q = np.array(target_db.q, dtype=np.float64)
        self._raw = np.hstack([target_db.s] + [db.s for db in obstacles]).astype(np.float64)
        self._m = target_db.n_features
        widths = [db.n_features for db in obstacles]
        self._bounds = np.cumsum([self._m, *widths])
        self._P, self._N = self._q.shape
        self._k = int(min(k, self._P - 1))
        self._estimator = estimator
        self._curvature = curvature
        self._n_query = int(min(n_transfer + 1, self._P))
        self._n_use = int(min(n_transfer, self._P))
        self._kdtree = cKDTree(self._q)
        M_all = self._raw.shape[1]
        self._done = np.zeros(self._P, dtype=bool)
        self._ok = np.zeros(self._P, dtype=bool)
        self._s = np.full((self._P, M_all), np.nan)
        self._J = np.full((self._P, M_all, self._N), np.nan)
        self._radius = (
            float(exploration_radius)
            if exploration_radius is not None
            else self._default_radius()
        )
        # The last query's neighbourhood (see _nearest): its centre, its samples (every
        # sample nearer the centre than _near_r), their joints.
        self._near_centre: Array | None = None
        self._near_idx = np.empty(0, dtype=np.intp)
        self._near_q = np.empty((0, self._N))
        self._near_r = 0.0

    def _default_radius(self) -> float:
        probes = np.unique(np.linspace(0, self._P - 1, min(self._P, _RADIUS_PROBES)).astype(int))
        kq = min(self._k + 1, self._P)
        d, _ = self._kdtree.query(self._q[probes], k=kq)
        d = np.asarray(d).reshape(probes.size, -1)
        return float(_RADIUS_FRACTION * np.median(d[:, -1]))

    # -------------------------------------------------------------- properties

    @property
    def n_joints(self) -> int:
        """N."""
        return self._N

    @property
    def n_features(self) -> int:
        """M, the target's features."""
        return self._m

    @property
    def obstacle_widths(self) -> tuple[int, ...]:
        """Features of each obstacle."""
        return tuple(int(w) for w in np.diff(self._bounds))

    @property
    def n_samples(self) -> int:
        """P, the stored samples."""
        return self._P

    @property
    def exploration_radius(self) -> float:
        """Refusal distance in radians."""
        return self._radius

    @property
    def q(self) -> Array:
        """The stored joint vectors, (P, N), read-only."""
        view = self._q.view()
        view.flags.writeable = False
        return view

    @property
    def readings(self) -> Array:
        """The stored features, target then obstacles, (P, M + sum M_k), read-only."""
        view = self._raw.view()
        view.flags.writeable = False
        return view

    @property
    def obstacle_bounds(self) -> tuple[int, ...]:
        """Column offsets of the obstacles in the features: obstacle k is ``[b[k], b[k+1])``,
        ``b[0] = M`` (empty after M for no obstacle)."""
        return (self._m, *(int(b) for b in self._bounds[1:]))

    def split(self, f: Array) -> tuple[Array, tuple[Array, ...]]:
        """Split features (..., M + sum M_k) into the target's and each obstacle's."""
        parts = np.split(f, self._bounds[:-1], axis=-1)
        return parts[0], tuple(parts[1:])

    def nearest_samples(self, q: Array, k: int) -> IntArray:
        """Indices of the ``k`` stored samples nearest to ``q`` (N,), nearest first."""
        _, idx = self._kdtree.query(q, k=min(int(k), self._P))
        return np.atleast_1d(idx)

    def samples_near(self, q: Array, radius: float) -> IntArray:
        """Indices (sorted, unique) of the stored samples within ``radius`` (rad) of any of
        the joint vectors ``q`` (K, N)."""
        check_positive(radius, "radius")
        q = np.atleast_2d(np.asarray(q, float))
        if q.shape[1] != self._N:
            raise InputError(f"q must have {self._N} columns, got shape {q.shape}")
        hits = self._kdtree.query_ball_point(q, float(radius))
        out = np.unique(np.concatenate([np.asarray(h, dtype=np.intp) for h in hits]))
        return out.astype(np.intp)

    def robust_target(self, p: int) -> tuple[Array, Array]:
        """Robust target features (M,) and joints (N,) of stored sample ``p`` (read-only views).

        The sample must have been estimated (see :meth:`sample_estimates`).
        """
        return self._s[p, : self._m], self._q[p]

    # -------------------------------------------------------------- per-sample estimates

    def precompute(self, batch: int = 512) -> None:
        """Estimate every sample now (otherwise each is estimated the first time it is needed)."""
        check_positive(batch, "batch", integer=True)
        todo = np.flatnonzero(~self._done)
        for start in range(0, todo.size, batch):
            self._compute(todo[start : start + batch])

    def sample_estimates(self, idx: Any) -> tuple[Array, Array, NDArray[np.bool_]]:
        """Robust features and Jacobians of stored samples.

        Parameters
        ----------
        idx : array_like of int, shape (B,)
            Sample indices.

        Returns
        -------
        s : ndarray, shape (B, M + sum M_k)
            Readings with outlier and lost points replaced.
        J : ndarray, shape (B, M + sum M_k, N)
        ok : ndarray of bool, shape (B,)
            Whether the fit succeeded (else ``s`` and ``J`` are not to be used).
        """
        idx = np.asarray(idx)
        if idx.ndim != 1 or not (idx.size == 0 or np.issubdtype(idx.dtype, np.integer)):
            raise InputTypeError(f"idx must be a 1-D array of sample indices, got {idx.dtype}")
        if idx.size and (idx.min() < 0 or idx.max() >= self._P):
            raise InputError(f"idx must lie in [0, {self._P}), got [{idx.min()}, {idx.max()}]")
        self._ensure(idx)
        return self._s[idx].copy(), self._J[idx].copy(), self._ok[idx].copy()

    def _ensure(self, idx: IntArray) -> None:
        if not self._done[idx].all():
            self._compute(np.unique(idx[~self._done[idx]]))

    def _compute(self, idx: IntArray) -> None:
        """The robust K+1 fit at each sample of ``idx`` from its K nearest *other* samples."""
        B, k = idx.size, self._k
        _, nb = self._kdtree.query(self._q[idx], k=k + 1)
        nb = np.asarray(nb).reshape(B, k + 1)
        # Drop the sample itself (or, for an exact duplicate ranked first, the farthest).
        keep = nb != idx[:, None]
        keep[~(~keep).any(axis=1), -1] = False
        nb = nb[keep].reshape(B, k)
        est = local_estimate_batch(
            self._q[idx], self._raw[idx], self._q[nb], self._raw[nb],
            estimator=self._estimator, pointwise=True, curvature=self._curvature,
        )
        # The fit's status is its worst point's, and a failed point's rows are NaN. A sample is
        # usable when every *target* point was fitted; an obstacle point that (almost) no
        # neighbour tracked -- out of view -- stays NaN and counts as untracked.
        m = self._m
        ok = np.isfinite(est.s[:, :m]).all(axis=1) & np.isfinite(est.J[:, :m]).all(axis=(1, 2))
        self._s[idx] = est.s
        self._J[idx] = est.J
        self._ok[idx] = ok
        self._done[idx] = True
        logger.debug("estimated %d samples (%d failed)", B, int((~self._ok[idx]).sum()))

    # -------------------------------------------------------------- prediction

    def predict(self, q: Any) -> Prediction:
        """Features and Jacobians at ``q`` (N,) by first-order transfer from the nearest samples."""
        q = as_array(q, "q", shape=(self._N,))
        out, d1, status = self.predict_unchecked(q)
        M_all = self._raw.shape[1]
        f, J = out if out is not None else (np.full(M_all, np.nan), np.full((M_all, self._N),
                                                                              np.nan))
        s, s_obs = self.split(f)
        Js, J_obs = self.split(J.T)
        return Prediction(
            q=q.copy(), s=s, J=Js.T.copy(), s_obstacles=s_obs,
            J_obstacles=tuple(Jo.T.copy() for Jo in J_obs), nearest_distance=d1, status=status,
        )

    def _nearest(self, q: Array) -> tuple[Array, IntArray]:
        """Distances and indices of the ``n_transfer + 1`` samples nearest ``q``, nearest
        first: the k-d tree's answer (its distances bit for bit; up to the order of exact ties).

        The last tree query kept the ``_NEAR_CACHE`` samples nearest its point ``c``: every
        sample nearer ``c`` than ``r`` (the farthest of them). A sample outside them is at
        least ``r - |q - c|`` from ``q``; when the wanted ones among them are all nearer than
        that, they are the nearest of all, found without the tree."""
        k = self._n_query
        c = self._near_centre
        if c is not None:
            off = q - c
            delta = float(np.sqrt(off @ off))
            diff = self._near_q - q
            # Squares summed joint by joint, in order: the tree's own arithmetic, bit for bit.
            sq = diff[:, 0] * diff[:, 0]
            for j in range(1, self._N):
                sq += diff[:, j] * diff[:, j]
            dd = np.sqrt(sq)
            part = np.argpartition(dd, k - 1)[:k] if dd.size > k else np.arange(dd.size)
            order = part[np.argsort(dd[part], kind="stable")]
            if float(dd[order[-1]]) + delta < self._near_r:
                return dd[order], self._near_idx[order]
        K = min(max(_NEAR_CACHE, k), self._P)
        d, idx = self._kdtree.query(q, k=K)
        d, idx = np.atleast_1d(d), np.atleast_1d(idx)
        self._near_centre = np.array(q, dtype=np.float64)
        self._near_idx = idx
        self._near_q = self._q[idx]
        self._near_r = float("inf") if K == self._P else float(d[-1])
        return d[:k], idx[:k]

    def predict_unchecked(
        self, q: Array, ahead: Array | None = None
    ) -> tuple[tuple[Array, Array] | None, float, str]:
        """All features and Jacobians at a float64 ``q`` (N,), for hot loops: no input checks.

        Returns ``((f, J), nearest_distance, status)``: ``f`` (M + sum M_k,), ``J``
        (M + sum M_k, N), or ``(None, nearest_distance, status)`` when nothing is predicted.

        ``ahead`` (N,), optional: the step a walk is taking. When samples must be fitted, the
        ones the next steps along it will blend are fitted in the same batch (one batch of
        robust fits costs about as much as four more samples in it); otherwise the nearest
        ``_PREFETCH``. Only which samples are fitted when depends on it, not the prediction.
        """
        d, idx = self._nearest(q)
        return self._blend(q, d, idx, ahead)

    def _blend(self, q: Array, d: Array, idx: IntArray, ahead: Array | None = None
               ) -> tuple[tuple[Array, Array] | None, float, str]:
        """:meth:`predict_unchecked` at ``q`` from its nearest samples ``idx`` (at ``d``)."""
        d1 = float(d[0])
        if d1 > self._radius:
            return None, d1, "outside"
        # Only the n_use nearest are blended; the next one gives R (its distance alone).
        if not self._done[idx[: self._n_use]].all():
            if ahead is not None:
                steps = q + np.arange(_PREFETCH_STEPS)[:, None] * ahead
                _, wide = self._kdtree.query(steps, k=self._n_use)
            else:
                _, wide = self._kdtree.query(q, k=min(_PREFETCH, self._P))
            self._ensure(np.concatenate([idx[: self._n_use], np.ravel(wide)]))
        ok = self._ok[idx]
        if d1 == 0.0 and ok[0]:
            return (self._s[idx[0]].copy(), self._J[idx[0]].copy()), d1, "ok"
        n = self._n_use
        use, du, oku = idx[:n], d[:n], ok[:n]
        R = float(d[-1]) if d.size > n else float(d[-1]) * (1.0 + 1e-9) + 1e-300
        if d1 > 0.0 and oku.all():
            # The common case, without the guards below (the same arithmetic).
            w = ((R - du) / (R * du)) ** 2
            if w.min() > 0.0:
                Ju = self._J[use]
                Fu = self._s[use] + np.einsum("jmn,jn->jm", Ju, q - self._q[use])
                if np.isfinite(Fu).all():
                    w /= w.sum()
                    return (w @ Fu, np.einsum("j,jmn->mn", w, Ju)), d1, "ok"
        if not oku.any():
            return None, d1, "no_estimate"
        with np.errstate(divide="ignore", invalid="ignore"):
            w = np.where(oku, ((R - du) / (R * du)) ** 2, 0.0)
        w = np.where(np.isfinite(w), w, 0.0)
        if not w.sum() > 0.0:
            # Every usable sample ties at R: no distance information, equal weights.
            w = oku.astype(np.float64)
        # Only weighted samples take part: a failed sample's NaNs survive a zero weight.
        keep = w > 0
        use, w = use[keep], w[keep]
        Ju = self._J[use]
        Fu = self._s[use] + np.einsum("jmn,jn->jm", Ju, q - self._q[use])  # (n, M_all)
        if np.isfinite(Fu).all():
            w /= w.sum()
            return (w @ Fu, np.einsum("j,jmn->mn", w, Ju)), d1, "ok"
        # Some obstacle point is untracked at some of the samples: blend each feature over the
        # samples that know it, NaN where none does (the target's are known at every ok sample).
        Wf = np.where(np.isfinite(Fu), w[:, None], 0.0)
        tot = Wf.sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            f = np.where(tot > 0, (Wf * np.nan_to_num(Fu)).sum(axis=0) / tot, np.nan)
            J = np.einsum("jm,jmn->mn", Wf, np.nan_to_num(Ju)) / tot[:, None]
        J[~(tot > 0)] = np.nan
        return (f, J), d1, "ok"

    def _rows(self, q: Array) -> tuple[Array, Array, NDArray[np.bool_], Array, IntArray,
                                       NDArray[np.bool_]]:
        """The empty outputs of a batch (B rows), the k-d tree's distances and indices of
        each row's nearest samples, and the rows within the exploration radius."""
        B = q.shape[0]
        M_all = self._raw.shape[1]
        f = np.full((B, M_all), np.nan)
        J = np.full((B, M_all, self._N), np.nan)
        ok = np.zeros(B, dtype=bool)
        if B == 0:
            return f, J, ok, np.zeros((0, 0)), np.zeros((0, 0), dtype=np.intp), ok.copy()
        d, idx = self._kdtree.query(q, k=self._n_query)
        d, idx = d.reshape(B, -1), idx.reshape(B, -1)
        return f, J, ok, d, idx, d[:, 0] <= self._radius

    def predict_rows_unchecked(self, q: Array) -> tuple[Array, Array, NDArray[np.bool_]]:
        """:meth:`predict_unchecked` of each row of ``q`` (B, N), bit for bit, with one k-d
        tree query and one batch of robust fits for all rows (the blend row by row, the same
        arithmetic); outputs as :meth:`predict_batch_unchecked`'s."""
        f, J, ok, d, idx, inside = self._rows(q)
        if inside.any():
            self._ensure(idx[inside, : self._n_use].ravel())
        for b in np.flatnonzero(inside):
            out, _, _ = self._blend(q[b], d[b], idx[b])
            if out is not None:
                f[b], J[b] = out
                ok[b] = True
        return f, J, ok

    def predict_batch_unchecked(self, q: Array) -> tuple[Array, Array, NDArray[np.bool_]]:
        """:meth:`predict_unchecked` at ``B`` float64 joint vectors at once (no input checks).

        One k-d tree query and one batch of robust fits for the whole batch; the rows of the
        common case (every blended sample fitted, no sample at distance 0) are blended in one
        pass, the others one by one with :meth:`predict_unchecked`.

        Parameters
        ----------
        q : ndarray, shape (B, N)

        Returns
        -------
        f : ndarray, shape (B, M + sum M_k)
            Predicted features (NaN rows where nothing is predicted).
        J : ndarray, shape (B, M + sum M_k, N)
        ok : ndarray of bool, shape (B,)
            Whether row ``b`` was predicted (:meth:`predict_unchecked`'s status ``"ok"``).
        """
        f, J, ok, d, idx, inside = self._rows(q)
        if not inside.any():
            return f, J, ok
        self._ensure(idx[inside].ravel())
        n = self._n_use
        use, du = idx[:, :n], d[:, :n]
        R = d[:, -1] if d.shape[1] > n else d[:, -1] * (1.0 + 1e-9) + 1e-300
        common = inside & (du[:, 0] > 0.0) & self._ok[use].all(axis=1)
        rows = np.flatnonzero(common)
        if rows.size:
            with np.errstate(divide="ignore", invalid="ignore"):
                w = ((R[rows, None] - du[rows]) / (R[rows, None] * du[rows])) ** 2
            u = use[rows]
            Ju = self._J[u]  # (b, n, M_all, N)
            Fu = self._s[u] + np.einsum("bjmn,bjn->bjm", Ju, q[rows, None, :] - self._q[u])
            good = (w.min(axis=1) > 0.0) & np.isfinite(Fu).all(axis=(1, 2))
            w = w[good] / w[good].sum(axis=1, keepdims=True)
            g = rows[good]
            f[g] = np.einsum("bj,bjm->bm", w, Fu[good])
            J[g] = np.einsum("bj,bjmn->bmn", w, Ju[good])
            ok[g] = True
            common[rows[~good]] = False
        for b in np.flatnonzero(inside & ~common):
            out, _, _ = self.predict_unchecked(q[b])
            if out is not None:
                f[b], J[b] = out
                ok[b] = True
        return f, J, ok

