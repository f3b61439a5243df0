"""Where the loop's Jacobian comes from: Broyden's secant updates, or a memory of readings.

A :class:`JacobianSource` answers, at each reading, a Jacobian and the features to servo on
(with a memory: outlier points labelled and replaced) as a :class:`JacobianEstimate`, and learns
from each new reading. :func:`orthogonal_motions` is the classical initial estimate.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array, check_choice, check_positive
from uvsopt.control.protocols import Arm, Camera
from uvsopt.errors import InputError
from uvsopt.estimation.jacobian import MODELS, broyden_update, orthogonal_jacobian
from uvsopt.estimation.locality import LOCALITIES
from uvsopt.estimation.outliers import local_estimate

__all__ = [
    "BroydenSource",
    "JacobianEstimate",
    "JacobianSource",
    "MemorySource",
    "measured_points",
    "orthogonal_motions",
]

Array = NDArray[np.float64]



@dataclass
class JacobianEstimate:
    """What a Jacobian source returns at a reading."""

    J: Array                     # (M, N)
    s: Array                     # (M,) features to servo on (outlier points replaced)
    replaced: NDArray[np.bool_]  # (m,) points of the reading replaced
    ok: bool = True
    status: str = "ok"
    s_obstacles: tuple[Array, ...] = ()   # each (2 V_k,), lost vertices replaced
    J_obstacles: tuple[Array, ...] = ()   # each (2 V_k, N)
    # Each obstacle's image motion per step at dq = 0 (a moving obstacle's ds/dt); empty: none.
    ds_obstacles: tuple[Array, ...] = ()


class JacobianSource(Protocol):
    """Where the loop's Jacobian comes from: a secant update, or a memory of readings."""

    def estimate(
        self, q: Array, s: Array, s_obstacles: tuple[Array, ...] = ()
    ) -> JacobianEstimate: ...

    def observe(self, q: Array, s: Array) -> None: ...


class BroydenSource:
    """Broyden rank-one secant updates (2.17) from an initial Jacobian; no memory.

    Parameters
    ----------
    J0 : array (M, N)
        Initial estimate, e.g. from :func:`orthogonal_motions`.
    alpha : float
        Update rate, 0 < alpha <= 1.
    min_step : float
        Steps with a joint change (2-norm, radians) below this are not used for an update:
        on a tiny step the feature change is mostly tracker noise, and dividing it by
        ``dq^T dq`` would blow the estimate up.
    """

    def __init__(self, J0: Array, alpha: float = 0.5, min_step: float = 1e-2) -> None:
        self.J = as_array(J0, "J0", (None, None), copy=True)
        check_positive(alpha, "alpha")
        if alpha > 1:
            raise InputError(f"alpha must be in (0, 1], got {alpha!r}")
        self.alpha = float(alpha)
        self.min_step = float(check_positive(min_step, "min_step", allow_zero=True))
        self._prev: tuple[Array, Array] | None = None

    def estimate(
        self, q: Array, s: Array, s_obstacles: tuple[Array, ...] = ()
    ) -> JacobianEstimate:
        m = len(s) // 2
        return JacobianEstimate(J=self.J.copy(), s=s, replaced=np.zeros(m, bool))

    def observe(self, q: Array, s: Array) -> None:
        if self._prev is not None:
            q0, s0 = self._prev
            if np.linalg.norm(q - q0) < self.min_step:
                return  # keep the old reference: the secant grows until it is informative
            ds = s - s0
            rows = np.isfinite(ds)
            if rows.all():
                self.J = broyden_update(self.J, q - q0, ds, self.alpha)
            elif rows.any():
                # Update only the tracked rows: an untracked point says nothing about its motion.
                self.J[rows] = broyden_update(self.J[rows], q - q0, ds[rows], self.alpha)
        self._prev = (q.copy(), s.copy())


class MemorySource:
    """Robust Jacobians and outlier replacement from visual-motor memories (docs/method.md §3).

    At each reading: the robust local Jacobian of the target (and of each obstacle) from the K
    nearest stored samples in joint space, the reading's outlier points labelled and replaced,
    and -- with ``grow`` -- the reading appended to the memories with its outlier points
    stored as NaN (unknown): one mis-tracked frame does not become a stored outlier, and the
    memory's own predictions never become data (a reading with no measured target point at all
    is not appended).

    The obstacle memories share the target memory's joint vectors (one exploration records all
    of them), so one neighbour search serves all, and the point-wise fits of the target and of
    the obstacle vertices run as one batch (point-wise fits are independent, so this is the
    same estimate as one fit per memory, in about half the time). Memories that are not aligned
    on q are estimated one by one.

    Where a fit fails for some points (too few tracked neighbours, rank deficiency), those
    Jacobian rows keep their last good value, and an obstacle vertex that is neither tracked nor
    replaceable keeps its last known position; the estimate's ``status`` says so.

    Parameters
    ----------
    target_db : VisualMotorDatabase
        The target's memory (P, N) -> (P, M).
    obstacle_dbs : sequence of VisualMotorDatabase
        One per obstacle, (P, N) -> (P, 2 V_k).
    k : int
        Neighbours per estimate (the source: 100).
    estimator : str
        M-estimator name ("gm" default; "ls" is the LLS baseline).
    grow : bool
        Append every reading to the memories.
    replacement : str, optional
        Replacement of outlier points ("transfer" or "median"); None: the estimator's default.
    model : str
        Neighbourhood model of the fit (``"linear"``, ``"auto"``, ``"quadratic"``; see
        :func:`uvsopt.estimation.jacobian.robust_jacobian`).
    locality : {"adaptive", "fixed"}
        How many of the K neighbours the first-order fit uses per point
        (:func:`uvsopt.estimation.outliers.local_estimate`): ``"adaptive"`` fits the nearest
        half or quarter of the inlier rows where cross-validation finds the map curved across
        the K nearest (a sparse memory), ``"fixed"`` all of them. It applies to
        ``model="linear"`` with a robust estimator; the other models and least squares always
        use all rows.
    """

    def __init__(
        self,
        target_db: Any,
        obstacle_dbs: Sequence[Any] = (),
        *,
        k: int = 100,
        estimator: str = "gm",
        grow: bool = True,
        replacement: str | None = None,
        model: str = "linear",
        locality: str = "adaptive",
    ) -> None:
        self.target_db = target_db
        self.obstacle_dbs = tuple(obstacle_dbs)
        self.k = int(check_positive(k, "k", integer=True))
        self.estimator = estimator
        self.grow = grow
        self.replacement = replacement
        self.model = check_choice(model, "model", MODELS)
        self.locality = check_choice(locality, "locality", LOCALITIES)
        self._sizes = (target_db.n_features, *(db.n_features for db in self.obstacle_dbs))
        self._last_J: list[Array | None] = [None] * len(self._sizes)
        self._last_s: list[Array | None] = [None] * len(self._sizes)
        self._aligned = self._check_aligned()

    def _check_aligned(self) -> bool:
        q = self.target_db.q
        return all(len(db) == len(q) and np.array_equal(db.q, q) for db in self.obstacle_dbs)

    def _fits(self, q: Array, readings: list[Array | None]) -> list[Any]:
        """One LocalEstimate-like (J, s, outlier_points, status) per memory."""
        kw: dict[str, Any] = {"model": self.model}
        if self.model == "linear" and self.estimator != "ls":
            kw["locality"] = self.locality
        if self.replacement is not None:
            kw["replacement"] = self.replacement
        dbs = (self.target_db, *self.obstacle_dbs)
        if not self.obstacle_dbs or not self._aligned:
            return [db.estimate(q, r, self.k, self.estimator, **kw)
                    for db, r in zip(dbs, readings, strict=True)]
        if any(len(db) != len(self.target_db) for db in self.obstacle_dbs):
            self._aligned = False  # someone grew one memory alone: estimate one by one
            return self._fits(q, readings)
        idx, _ = self.target_db.neighbours(q, self.k)
        s_nb = np.hstack([db.s[idx] for db in dbs])
        s_all = np.concatenate([np.full(n, np.nan) if r is None else r
                                for r, n in zip(readings, self._sizes, strict=True)])
        est = local_estimate(q, s_all, self.target_db.q[idx], s_nb, estimator=self.estimator,
                             pointwise=True, **kw)
        out, row, pt = [], 0, 0
        for n in self._sizes:
            out.append(_Block(est.J[row:row + n], est.s[row:row + n],
                              est.outlier_points[pt:pt + n // 2], est.status))
            row, pt = row + n, pt + n // 2
        return out

    def estimate(
        self, q: Array, s: Array, s_obstacles: tuple[Array, ...] = ()
    ) -> JacobianEstimate:
        n_obs = len(self.obstacle_dbs)
        readings: list[Array | None] = [s] + [
            s_obstacles[i] if i < len(s_obstacles) else None for i in range(n_obs)
        ]
        fits = self._fits(q, readings)
        notes: list[str] = []
        outvoted = self._reading_outvotes_memory(fits, readings)
        if outvoted is not None:
            notes.append(outvoted[0])
        Js, ss, stored = [], [], []
        for b, (fit, reading) in enumerate(zip(fits, readings, strict=True)):
            J = np.array(fit.J, dtype=float)
            bad = ~np.isfinite(J).all(axis=1)
            if bad.any():
                # Keep servoing on the last good rows rather than on garbage; say so.
                last = self._last_J[b]
                J[bad] = 0.0 if last is None else last[bad]
                what = "target" if b == 0 else f"obstacle {b - 1}"
                notes.append(f"{fit.status}: {what} rows {np.flatnonzero(bad).tolist()} "
                             + ("zero" if last is None else "from the last good Jacobian"))
            if np.isfinite(J).all() and np.any(J):
                self._last_J[b] = J
            sb = np.array(fit.s, dtype=float)
            replaced_b = np.asarray(fit.outlier_points, bool)
            if reading is not None:
                # A point the fit could not label keeps its reading (NaN if untracked), and so
                # does one kept because the reading outvoted the memory.
                keep_b = ~np.isfinite(sb)
                if outvoted is not None:
                    keep_b |= np.repeat(outvoted[1][b], 2)
                    replaced_b = replaced_b & ~outvoted[1][b]
                sb = np.where(keep_b, reading, sb)
            # What the memory stores: the reading, NaN where it was untracked or replaced.
            stored.append(np.full(len(sb), np.nan) if reading is None
                          else np.where(np.repeat(replaced_b, 2), np.nan, reading))
            if b == 0:
                outlier_points = replaced_b
            if b > 0:
                lost = ~np.isfinite(sb)
                last_s = self._last_s[b]
                if lost.any() and last_s is not None:
                    sb[lost] = last_s[lost]
                    notes.append(f"obstacle {b - 1} vertices held at their last position")
            if np.isfinite(sb).all():
                self._last_s[b] = sb
            Js.append(J)
            ss.append(sb)
        s_used = ss[0]
        # The memory stores what was measured: a replaced point (an outlier, or lost and
        # predicted) is stored as NaN, never as the memory's own prediction, and a reading
        # with no measured target point not at all. Stored predictions let the memory confirm
        # itself: the servo's newest samples are the next query's nearest neighbours, so its
        # residual scale there collapses and the next true measurement looks like an outlier
        # (E7, a small memory: IRLS stalled in 2 of 20 seeds that way).
        if (self.grow and s is not None and np.isfinite(s_used).all()
                and measured_points(s, outlier_points).any()
                and self.target_db.add(q, stored[0])):
            for db, row in zip(self.obstacle_dbs, stored[1:], strict=True):
                db.add(q, row)
        J = Js[0]
        ok = bool(np.isfinite(J).all() and np.any(J))
        status = fits[0].status if not notes else "; ".join(notes)
        return JacobianEstimate(
            J=J, s=s_used, replaced=outlier_points, ok=ok,
            status=status if ok else f"no usable Jacobian ({status})",
            s_obstacles=tuple(ss[1:]), J_obstacles=tuple(Js[1:]),
        )

    @staticmethod
    def _reading_outvotes_memory(
        fits: list[Any], readings: list[Array | None]
    ) -> tuple[str, list[NDArray[np.bool_]]] | None:
        """Points (per memory, (m_b,)) whose reading is kept against the fit's label, or None.

        A tracker fault corrupts a few points of a frame; when more than half of the tracked
        points (target and obstacle vertices pooled) disagree with the memory's prediction,
        the prediction is the outlier: a robust fit cannot label a majority of its data
        outliers (its breakdown point), and the usual cause is a query outside the region
        the memory covers (the affine fit extrapolates) or a wrong joint reading. Replacing
        the whole reading by that prediction would servo on it and, as such readings are not
        stored, keep the memory from ever learning the new region. The readings are then kept,
        except points that disagree by more than ``3`` times the median disagreement (a tracker
        fault on top of the shifted prediction). It takes at least three disagreeing points:
        with two (a frame mostly lost), one fault and one shifted point cannot be told apart.
        """
        seen, labels, dist = [], [], []
        for fit, reading in zip(fits, readings, strict=True):
            lab = np.asarray(fit.outlier_points, bool)
            if reading is None:
                seen.append(np.zeros(lab.shape, bool))
                labels.append(lab)
                dist.append(np.zeros(lab.shape))
                continue
            ok = np.isfinite(reading.reshape(-1, 2)).all(axis=1)
            seen.append(ok)
            labels.append(lab & ok if lab.shape == ok.shape else np.zeros(ok.shape, bool))
            diff = (reading - np.asarray(fit.s, float)).reshape(-1, 2)
            dist.append(np.where(ok, np.sqrt((diff**2).sum(axis=1)), np.nan))
        n_tracked = sum(int(x.sum()) for x in seen)
        n_labelled = sum(int(x.sum()) for x in labels)
        if not (2 * n_labelled > n_tracked and n_labelled >= 3):
            return None
        d_med = float(np.median(np.concatenate([d[lab] for d, lab in zip(dist, labels,
                                                                          strict=True)])))
        keep = [lab & (d <= 3.0 * d_med) for d, lab in zip(dist, labels, strict=True)]
        n_kept = sum(int(k.sum()) for k in keep)
        return (f"reading kept: {n_labelled} of {n_tracked} tracked points disagreed with the "
                f"memory's prediction (median {d_med:.3g} px), {n_kept} kept"), keep

    def observe(self, q: Array, s: Array) -> None:
        """Nothing to do: the memory learns in :meth:`estimate`, once outliers are replaced."""


@dataclass(frozen=True)
class _Block:
    """One memory's share of a batched fit (the fields of LocalEstimate the loop uses)."""

    J: Array
    s: Array
    outlier_points: NDArray[np.bool_]
    status: str


def orthogonal_motions(arm: Arm, camera: Camera, delta: float = 0.02) -> Array:
    """Estimate the Jacobian (M, N) by one small motion of each joint in turn (2.14)-(2.15).

    Each joint moves by ``delta`` radians and back. Not usable online (extra motions), but the
    classical initial estimate and the source's accuracy reference.
    """
    check_positive(delta, "delta")
    q0 = arm.read_joints()
    s0 = camera.read_features()
    rows = []
    for j in range(len(q0)):
        step = np.zeros(len(q0))
        step[j] = delta
        arm.command(step)
        rows.append(camera.read_features() - s0)
        arm.command(-step)
    return orthogonal_jacobian(np.array(rows), delta)


def measured_points(s: Array, replaced: Any) -> NDArray[np.bool_]:
    """Target points (m,) of a reading that were measured: tracked, and not replaced."""
    seen = np.isfinite(s.reshape(-1, 2)).all(axis=1)
    rep = np.asarray(replaced, dtype=bool)
    return seen & ~rep if rep.shape == seen.shape else seen
