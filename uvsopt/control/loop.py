"""The closed servo loop, talking to the arm and the camera through two small protocols.

A real robot driver implements :class:`Arm` (read joints, command a joint step) and
:class:`Camera` (read features); so does the simulator. This module never imports it.

Each step: read (q, s); get a Jacobian (and, with memory, outlier-replaced features) from a
:class:`JacobianSource`; compute a step with a :class:`StepLaw`; command it; let the source
learn from the new reading. Stop when the image error is below tolerance or the budget ends.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array, check_positive
from uvsopt.control.law import image_error_rms, uvs_step
from uvsopt.errors import InputError
from uvsopt.estimation.jacobian import broyden_update, orthogonal_jacobian
from uvsopt.estimation.outliers import local_estimate

Array = NDArray[np.float64]
log = logging.getLogger(__name__)


@runtime_checkable
class Arm(Protocol):
    """A joint-space arm: read the joint vector, command a joint increment."""

    def read_joints(self) -> Array: ...

    def command(self, dq: Array) -> None: ...


@runtime_checkable
class Camera(Protocol):
    """A feature tracker: the current target features (M,), NaN where not tracked."""

    def read_features(self) -> Array: ...


@runtime_checkable
class ObstacleCamera(Protocol):
    """A tracker that also follows obstacles: each obstacle's tracked vertices (2 V_k,)."""

    def read_obstacle_features(self) -> tuple[Array, ...]: ...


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
    ) -> None:
        self.target_db = target_db
        self.obstacle_dbs = tuple(obstacle_dbs)
        self.k = int(check_positive(k, "k", integer=True))
        self.estimator = estimator
        self.grow = grow
        self.replacement = replacement
        self._sizes = (target_db.n_features, *(db.n_features for db in self.obstacle_dbs))
        self._last_J: list[Array | None] = [None] * len(self._sizes)
        self._last_s: list[Array | None] = [None] * len(self._sizes)
        self._aligned = self._check_aligned()

    def _check_aligned(self) -> bool:
        q = self.target_db.q
        return all(len(db) == len(q) and np.array_equal(db.q, q) for db in self.obstacle_dbs)

    def _fits(self, q: Array, readings: list[Array | None]) -> list[Any]:
        """One LocalEstimate-like (J, s, outlier_points, status) per memory."""
        kw = {} if self.replacement is None else {"replacement": self.replacement}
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
                and _measured_points(s, outlier_points).any()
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


StepLaw = Callable[[Array, Array, Array, JacobianEstimate], tuple[Array, dict[str, Any]]]

#: Far outside any image: where an obstacle with no known vertex is put for the QP, so that
#: its constraints stay switched off (and the step's info says so).
_FAR_AWAY = -1e6


def pinv_law(gain: float = 0.3, max_step: float | None = 0.05) -> StepLaw:
    """The unconstrained pseudo-inverse law of docs/method.md section 1 as a loop step law."""

    def law(q: Array, s: Array, s_goal: Array, est: JacobianEstimate) -> tuple[Array, dict]:
        if not est.ok:
            return np.zeros(len(q)), {"law_status": "no_jacobian"}
        return uvs_step(est.J, est.s, s_goal, gain, max_step=max_step), {"law_status": "ok"}

    return law


def qp_law(servo: Any) -> StepLaw:
    """The constrained QP step (:class:`uvsopt.control.qp.QPServo`) as a loop step law.

    Points the memory could not replace (still NaN) are held at their goal value, so they
    neither drive the step nor enter the QP as numbers. An obstacle with an unknown vertex is
    left out of the step (its constraints put far away) and listed in ``obstacles_unknown``.

    The step's info holds the QP's status, solve time, largest slack, the number and names of
    the binding constraints, and the smallest measured FOV and occlusion margins (px).

    It also holds ``constraint_events`` when the tracker has just lost a target point that has
    probably crossed the image border or gone behind an obstacle, which the controller cannot
    see otherwise (the lost point is replaced by the memory's prediction, from a Jacobian that
    may be what took it out). Where the lost point is now is estimated from the readings
    alone: the step's image motion, a similarity transform fitted to the points tracked in
    both readings, applied to its last position; an event when that estimate is less than half
    the safety distance (``zeta_fov / 2``, ``zeta_vov / 2``) from the border or the obstacle
    (a tracker loses a point only once it is out). A dropout elsewhere, and a loss of the whole
    frame (nothing to estimate the motion from), are not events. Each event is
    ``{"constraint": name, "margin_px": margin at the last reading, "estimated_margin_px"}``.
    The detector (its half-safety-distance threshold, the similarity fit) was developed on the
    failures of the fault campaign at campaign seed 0; docs/fault_campaign.md reports it on
    campaign seed 1000, whose seeds it never saw.

    With robust dampers (``servo.settings.prediction_tol_px > 0``) the law measures, for every
    target point and obstacle vertex seen at two consecutive steps, how far its displacement
    was from the one predicted, ``J dq``: beyond the tolerance, that error divided by the step
    ``||dq||_1`` is the point's gradient error ``r`` (px/rad; halved at every step without new
    evidence), which tightens its dampers at the next step by ``r ||dq||_1`` (see
    :mod:`uvsopt.control.qp`). A point whose Jacobian rows are wrong is thus kept from
    taking a large step toward its limit, while well-predicted points are not slowed.
    """

    names = np.asarray(servo.constraint_names)
    is_fov = np.char.startswith(names, "fov")
    st = servo.settings
    near = np.where(is_fov, st.zeta_fov, st.zeta_vov)
    # The target point of every constraint: "fov:p<i>:<side>" and "vov:o<k>:p<i>".
    point_of = np.array([int(n.split(":")[1 if n.startswith("fov") else 2][1:])
                         for n in servo.constraint_names], dtype=np.intp)
    last: dict[str, Array] = {}
    tol = float(getattr(st, "prediction_tol_px", 0.0))
    m_pts = servo.n_features // 2
    sizes = tuple(servo.obstacle_sizes)
    # Columns of every constraint in the per-point error vector [target (m), obstacle
    # vertices ...]: FOV rows use their point; an occlusion row its point and its obstacle.
    starts = np.cumsum((m_pts, *sizes))[:-1] if sizes else np.zeros(0, np.intp)
    obstacle_of = np.array([-1 if n.startswith("fov") else int(n.split(":")[1][1:])
                            for n in servo.constraint_names], dtype=np.intp)
    track: dict[str, Any] = {"r": np.zeros(m_pts + sum(sizes))}
    # Which of a point's margins each constraint is: side 0-3 of FOV, 0 for occlusion.
    fov_side = np.array([("left", "right", "top", "bottom").index(n.split(":")[2])
                         if n.startswith("fov") else 0 for n in servo.constraint_names],
                        dtype=np.intp)

    def gradient_error(s: Array, est: JacobianEstimate) -> Array:
        """Per-constraint r (c,) from the last step's prediction errors (robust dampers)."""
        pos = np.concatenate([np.where(np.repeat(est.replaced, 2), np.nan, s),
                              *est.s_obstacles]).reshape(-1, 2)
        r = 0.5 * track["r"]
        if "pos" in track:
            moved = (pos - track["pos"]) - track["pred"]
            err = np.sqrt((moved**2).sum(axis=1))
            ok = np.isfinite(err)
            new = np.maximum(err - tol, 0.0) / max(track["step"], 1e-2)
            r[ok] = np.maximum(r[ok], new[ok])
        track["r"] = r
        per_point = r[point_of]
        if sizes:
            vov = obstacle_of >= 0
            k = obstacle_of[vov]
            worst = np.array([r[a:a + n].max() for a, n in zip(starts, sizes, strict=True)])
            per_point[vov] += worst[k]
        return per_point

    def remember(est: JacobianEstimate, s: Array, dq: Array) -> None:
        track["pos"] = np.concatenate([np.where(np.repeat(est.replaced, 2), np.nan, s),
                                       *est.s_obstacles]).reshape(-1, 2)
        J_all = np.vstack([est.J, *est.J_obstacles]) if est.J_obstacles else est.J
        track["pred"] = (J_all @ dq).reshape(-1, 2)
        track["step"] = float(np.abs(dq).sum())

    def events(s: Array, est: JacobianEstimate) -> list[dict[str, Any]]:
        # Measured points only (tracked and not labelled outliers): a mis-tracked reading
        # (E8's lost points read as (0, 0)) is neither a position to follow nor a motion.
        pts = np.where(np.repeat(np.asarray(est.replaced, bool), 2), np.nan, s).reshape(-1, 2)
        seen = np.isfinite(pts).all(axis=1)
        untracked = ~np.isfinite(s.reshape(-1, 2)).all(axis=1)
        out: list[dict[str, Any]] = []
        if "seen" in last and "margins" in last:
            lost = last["seen"] & untracked
            hit = lost[point_of] & np.isfinite(last["margins"])
            if hit.any():
                where = _follow_lost_points(last["points"], pts, lost)
                if where is not None:
                    now = _point_margins(where, servo.image_size, est.s_obstacles, m_pts)
                    hit &= now[point_of, np.maximum(obstacle_of + 1, 0), fov_side] < 0.5 * near
                    out = [{"constraint": str(names[i]), "margin_px": float(last["margins"][i]),
                            "estimated_margin_px": float(now[point_of[i],
                                                             max(obstacle_of[i] + 1, 0),
                                                             fov_side[i]])}
                           for i in np.flatnonzero(hit)]
        last["seen"] = seen
        last["points"] = pts.copy()
        return out

    def law(q: Array, s: Array, s_goal: Array, est: JacobianEstimate) -> tuple[Array, dict]:
        found = events(s, est)
        if not est.ok:
            last.pop("margins", None)
            last.pop("seen", None)
            track.pop("pos", None)
            info_nj: dict[str, Any] = {"law_status": "no_jacobian"}
            if found:
                info_nj["constraint_events"] = found
            return np.zeros(len(q)), info_nj
        s_used = np.where(np.isfinite(est.s), est.s, s_goal)
        obstacles, J_obs, unknown = [], [], []
        for k, (so, Jo) in enumerate(zip(est.s_obstacles, est.J_obstacles, strict=True)):
            if np.isfinite(so).all() and np.isfinite(Jo).all():
                obstacles.append(so)
                J_obs.append(Jo)
            else:
                unknown.append(k)
                far = np.full(len(so), _FAR_AWAY)
                far[0::2] += np.arange(len(so) // 2)  # distinct vertices, a valid polygon
                far[3::2] += np.arange(len(so) // 2 - 1) ** 2
                obstacles.append(far)
                J_obs.append(np.zeros_like(Jo))
        r = gradient_error(s, est) if tol > 0 else None
        # The step's inputs are the loop's own float arrays, of the servo's sizes: the QP's
        # unchecked path (its public step checks every argument, a third of its cost).
        res = servo._step_checked(np.asarray(q, float), s_used, np.asarray(s_goal, float),
                                  np.asarray(est.J, float), obstacles, J_obs, r)
        info: dict[str, Any] = {
            "law_status": res.status,
            "qp_solve_time": res.solve_time,
            "max_slack": float(np.max(res.slack)) if len(res.slack) else 0.0,
            "n_active": int(np.count_nonzero(res.active)),
            "active": names[res.active].tolist(),
            "min_fov_margin_px": _nanmin(res.margins[is_fov]),
            "min_occlusion_margin_px": _nanmin(res.margins[~is_fov]),
        }
        if unknown:
            info["obstacles_unknown"] = unknown
        if found:
            info["constraint_events"] = found
        if r is not None:
            info["max_tightening_px"] = float(np.max(res.tightening, initial=0.0))
            remember(est, s, res.dq)
        # Margins of the points as servoed on (measured, or the memory's replacement).
        m = res.margins
        last["margins"] = np.where(np.isfinite(m) & (np.abs(m) < 0.5 * abs(_FAR_AWAY)), m, np.inf)
        return res.dq, info

    return law


def _follow_lost_points(before: Array, now: Array, lost: NDArray[np.bool_]) -> Array | None:
    """Where the lost points (m, 2) probably are now, from the motion of those still tracked.

    The image motion of one step is fitted by a similarity transform (scale, rotation about
    the optical axis, translation: what the target's image does under small camera motions)
    to the points tracked in both readings, by least squares, and applied to the lost points'
    last positions. None when fewer than two points were tracked in both (a loss of the whole
    frame is the tracker's failure, not a point leaving the image).
    """
    both = np.isfinite(before).all(axis=1) & np.isfinite(now).all(axis=1)
    if both.sum() < 2:
        return None
    p, r = before[both], now[both]
    # [u' v'] = [a -b; b a] [u v] + t: linear in (a, b, tu, tv).
    rows = np.zeros((2 * len(p), 4))
    rows[0::2] = np.column_stack([p[:, 0], -p[:, 1], np.ones(len(p)), np.zeros(len(p))])
    rows[1::2] = np.column_stack([p[:, 1], p[:, 0], np.zeros(len(p)), np.ones(len(p))])
    a, b, tu, tv = np.linalg.lstsq(rows, r.reshape(-1), rcond=None)[0]
    out = now.copy()
    q = before[lost]
    out[lost] = np.column_stack([a * q[:, 0] - b * q[:, 1] + tu, b * q[:, 0] + a * q[:, 1] + tv])
    return out


def _point_margins(points: Array, image_size: tuple[float, float],
                   obstacles: Sequence[Array], m: int) -> Array:
    """Margins (m, 1 + K, 4) of image points: [FOV left, right, top, bottom], then the signed
    distance to each obstacle polygon (in slot 0; inf where the polygon is unknown)."""
    from uvsopt.constraints import _signed_distance

    width, height = image_size
    out = np.full((m, 1 + len(obstacles), 4), np.inf)
    u, v = points[:, 0], points[:, 1]
    out[:, 0] = np.column_stack([u, width - u, v, height - v])
    for k, so in enumerate(obstacles):
        poly = np.asarray(so, float).reshape(-1, 2)
        if np.isfinite(poly).all():
            d = _signed_distance(points, poly).d
            out[:, 1 + k, 0] = np.where(np.isfinite(d), d, np.inf)
    return out


def _nanmin(x: Array) -> float:
    """Smallest finite margin, leaving out those of obstacles put far away; NaN if none."""
    x = x[np.isfinite(x) & (np.abs(x) < 0.5 * abs(_FAR_AWAY))]
    return float(np.min(x)) if x.size else float("nan")


@dataclass(frozen=True)
class LoopSettings:
    """When the loop stops.

    Attributes
    ----------
    max_steps : int
        Step budget (status ``"max_steps"``).
    tol_px : float
        RMS image error (px) below which a step counts as settled.
    settle_steps : int
        Settled steps in a row for ``"converged"``: the error below ``tol_px``, on the features
        servoed on and on the measured (tracked, not replaced) points alone. A step with no
        measured point neither counts nor breaks the row.
    lost_patience : int
        Consecutive steps with no tracked (nor replaceable) target point for
        ``"lost_features"``; also when the error stalls after this many steps with no measured
        point (the loop servoing on memory predictions alone).
    stall_steps : int
        ``"stalled"`` (or ``"blocked"``) when the error has not fallen below
        ``(1 - stall_improvement)`` times its best value for this many steps; 0: never.
    stall_improvement : float
        Relative improvement that counts as progress.
    infeasible_patience : int
        Consecutive steps in which the law could not meet its constraints (QP status
        ``"soft"`` or ``"solver_failed"``) for ``"infeasible"``; 0: never.
    """

    max_steps: int = 300
    tol_px: float = 0.5
    settle_steps: int = 1
    lost_patience: int = 20
    stall_steps: int = 60
    stall_improvement: float = 0.02
    infeasible_patience: int = 20

    def __post_init__(self) -> None:
        check_positive(self.max_steps, "max_steps", integer=True)
        check_positive(self.tol_px, "tol_px")
        check_positive(self.settle_steps, "settle_steps", integer=True)
        check_positive(self.lost_patience, "lost_patience", integer=True)
        check_positive(self.stall_steps, "stall_steps", integer=True, allow_zero=True)
        check_positive(self.stall_improvement, "stall_improvement")
        if self.stall_improvement >= 1:
            raise InputError(
                f"stall_improvement must be in (0, 1), got {self.stall_improvement!r}"
            )
        check_positive(self.infeasible_patience, "infeasible_patience", integer=True,
                       allow_zero=True)


#: Every status a :class:`LoopResult` can end with, and what it means.
STATUSES: dict[str, str] = {
    "converged": "the image error stayed below tol_px for settle_steps steps in which target "
                 "points were measured (steps on memory predictions alone do not count), and "
                 "no constraint event was seen on the way",
    "converged_after_violation": "as converged, but on the way the tracker lost a target point "
                                 "where the image motion puts it across (or within half the "
                                 "safety distance of) the image border or an obstacle: a "
                                 "constraint event, a margin was probably violated",
    "max_steps": "the step budget ran out while the error was still falling",
    "lost_features": "no target point was tracked (nor replaceable) for lost_patience steps, "
                     "or the error stopped falling while no target point had been measured "
                     "for lost_patience steps (servoing on memory predictions alone)",
    "stalled": "the image error stopped falling (a local minimum, or a wrong Jacobian)",
    "blocked": "the image error stopped falling while safety constraints were binding: the "
               "goal cannot be reached without violating a margin (or not by a local path)",
    "infeasible": "the constraints could not be met (QP soft or failed) for "
                  "infeasible_patience steps: stopped",
}

_SOFT = ("soft", "solver_failed")


@dataclass
class LoopResult:
    """The closed loop's outcome and per-step log.

    ``status`` is one of :data:`STATUSES`; ``reason`` says in words why the loop stopped.
    ``info[t]`` holds step t's estimate status and the law's info (for the QP law: status,
    solve time, slack, binding constraints and measured margins), and ``"clipped"`` when the
    loop's guard changed the step (``"guard_clipped"`` when the law asked for a step out of
    the joint limits). ``constraint_events`` lists every probable
    margin violation the law reported (``{"step", "constraint", "margin_px",
    "estimated_margin_px"}``, see
    :func:`qp_law`); with any, a converged run ends ``"converged_after_violation"``.
    """

    status: str
    steps: int
    q: Array                      # (T, N) joint readings per step
    s: Array                      # (T, M) measured features
    s_used: Array                 # (T, M) features servoed on (outliers replaced)
    error_px: Array               # (T,) RMS image error of s_used
    replaced: NDArray[np.bool_]   # (T, m)
    step_time: Array              # (T,) seconds of computation per step
    info: list[dict[str, Any]] = field(default_factory=list)
    reason: str = ""
    constraint_events: list[dict[str, Any]] = field(default_factory=list)

    @property
    def converged(self) -> bool:
        """Reached the goal with no constraint event on the way (status ``"converged"``)."""
        return self.status == "converged"

    def log_arrays(self) -> dict[str, NDArray[Any]]:
        """The per-step log as arrays (for ``np.savez``): NaN / "" where a step has no value."""

        def column(key: str) -> Array:
            return np.array([float(i.get(key, np.nan)) for i in self.info])

        return {
            "q": self.q, "s": self.s, "s_used": self.s_used, "error_px": self.error_px,
            "replaced": self.replaced, "step_time": self.step_time,
            "law_status": np.array([str(i.get("law_status", "")) for i in self.info]),
            "estimate_status": np.array([str(i.get("status", "")) for i in self.info]),
            "active": np.array([",".join(i.get("active", ())) for i in self.info]),
            "n_active": column("n_active"), "max_slack": column("max_slack"),
            "qp_solve_time": column("qp_solve_time"),
            "min_fov_margin_px": column("min_fov_margin_px"),
            "min_occlusion_margin_px": column("min_occlusion_margin_px"),
            "clipped": np.array([bool(i.get("clipped", False)) for i in self.info]),
            "guard_clipped": np.array([bool(i.get("guard_clipped", False)) for i in self.info]),
            "constraint_events": np.array([len(i.get("constraint_events", ()))
                                           for i in self.info]),
        }


def _measured_points(s: Array, replaced: Any) -> NDArray[np.bool_]:
    """Target points (m,) of a reading that were measured: tracked, and not replaced."""
    seen = np.isfinite(s.reshape(-1, 2)).all(axis=1)
    rep = np.asarray(replaced, dtype=bool)
    return seen & ~rep if rep.shape == seen.shape else seen


_LIMIT_CLIP = "step clipped to the joint limits"


def _guard(dq: Array, q: Array, limits: tuple[Array, Array] | None) -> tuple[Array, list[str]]:
    """The command actually sent: finite, and with q + dq inside the joint limits."""
    notes = []
    if dq.shape != q.shape or not np.isfinite(dq).all():
        notes.append("non-finite or mis-shaped step replaced by zero")
        dq = np.zeros_like(q)
    if limits is not None:
        lo, hi = limits
        clipped = np.clip(dq, np.minimum(lo - q, 0.0), np.maximum(hi - q, 0.0))
        if not np.array_equal(clipped, dq):
            notes.append(_LIMIT_CLIP)
            dq = clipped
    return dq, notes


def run_servo(
    arm: Arm,
    camera: Camera,
    s_goal: Array,
    source: JacobianSource,
    law: StepLaw | None = None,
    settings: LoopSettings | None = None,
    *,
    q_limits: tuple[Any, Any] | None = None,
    callbacks: Sequence[Callable[[int, Array, Array], None]] = (),
) -> LoopResult:
    """Servo from the current reading to the goal image ``s_goal`` (M,), readings only.

    Parameters
    ----------
    arm, camera : Arm, Camera
        The two protocols.
    s_goal : array (M,)
        The goal image (teach by showing), pixels.
    source : JacobianSource
        Broyden, or a visual-motor memory.
    law : StepLaw, optional
        Default: :func:`pinv_law`.
    settings : LoopSettings, optional
    q_limits : (array (N,), array (N,)), optional
        Joint limits of the arm (what its driver publishes, not a model). Every command is
        clipped so that the read q plus the step stays inside them, whatever the law asked; a
        joint already outside is only allowed to move back. Clipped steps are marked in the log.
    callbacks : sequence of callables ``(t, q, s)``
        Called after every step with the new reading.

    Returns
    -------
    LoopResult
        Never raises for a failure of the method: a lost target, a stalled or blocked servo and
        an infeasible constraint set end the loop with their status (see :data:`STATUSES`).
    """
    settings = settings or LoopSettings()
    law = law or pinv_law()
    s_goal = as_array(s_goal, "s_goal", (None,))
    limits = None
    if q_limits is not None:
        limits = (as_array(q_limits[0], "q_limits[0]", (None,)),
                  as_array(q_limits[1], "q_limits[1]", (None,)))
    qs, ss, used, errs, reps, times, infos = [], [], [], [], [], [], []
    events: list[dict[str, Any]] = []
    status, reason = "max_steps", f"the budget of {settings.max_steps} steps ran out"
    settled = lost_for = blind_for = soft_for = 0
    best, best_t, active_steps = np.inf, 0, []
    q = arm.read_joints()
    s = camera.read_features()
    if s.shape != s_goal.shape:
        raise InputError(
            f"s_goal must have shape {s.shape} like the features, got {s_goal.shape}"
        )
    if limits is not None and not (limits[0].shape == limits[1].shape == q.shape):
        raise InputError(
            f"q_limits must be two arrays of shape {q.shape} like the joints, got "
            f"{limits[0].shape} and {limits[1].shape}"
        )
    source.observe(q, s)
    read_obstacles = camera.read_obstacle_features if isinstance(camera, ObstacleCamera) else (
        lambda: ())
    so = read_obstacles()
    for t in range(settings.max_steps + 1):
        t0 = time.perf_counter()
        est = source.estimate(q, s, so)
        err = image_error_rms(est.s, s_goal)
        tracked = bool(np.isfinite(est.s).any())
        lost_for = 0 if tracked else lost_for + 1
        measured = _measured_points(s, est.replaced)
        blind_for = 0 if measured.any() else blind_for + 1
        # Convergence needs evidence: the measured points themselves must be at the goal. With
        # at least half of the points measured, the memory's predictions of the others (off
        # by a few pixels under joint-reading noise) do not veto it either.
        sel = np.repeat(measured, 2)
        at_goal = measured.any() and image_error_rms(s[sel], s_goal[sel]) < settings.tol_px
        if not tracked or (2 * measured.sum() < measured.size and not err < settings.tol_px):
            settled = 0
        elif measured.any():
            settled = settled + 1 if at_goal else 0
        # else: the memory's predictions alone neither confirm nor refute convergence.
        if tracked and err < best * (1.0 - settings.stall_improvement):
            best, best_t, active_steps = err, t, []
        qs.append(q)
        ss.append(s)
        used.append(est.s)
        errs.append(err)
        reps.append(est.replaced)
        stop = None
        if settled >= settings.settle_steps:
            stop = ("converged", f"error {err:.3g} px below {settings.tol_px:g} px for "
                                 f"{settings.settle_steps} steps")
        elif lost_for >= settings.lost_patience:
            stop = ("lost_features", f"no target point tracked for {lost_for} steps")
        elif settings.stall_steps and t - best_t >= settings.stall_steps:
            binding = sum(active_steps) / max(len(active_steps), 1)
            kind = "blocked" if binding >= 0.5 else "stalled"
            why = (f"error {err:.3g} px has not fallen below {best:.3g} px by "
                   f"{settings.stall_improvement:.0%} in {t - best_t} steps")
            if blind_for >= settings.lost_patience:
                stop = ("lost_features", f"no target point measured for {blind_for} steps "
                                         f"(servoing on memory predictions alone), and the {why}")
            else:
                stop = (kind, why + (f"; constraints binding in {binding:.0%} of them"
                                     if binding else ""))
        elif settings.infeasible_patience and soft_for >= settings.infeasible_patience:
            stop = ("infeasible", f"constraints not met for {soft_for} steps in a row "
                                  f"(last: {infos[-1].get('law_status')}); stopped")
        elif t == settings.max_steps:
            stop = (status, reason)
        if stop is not None:
            status, reason = stop
            times.append(time.perf_counter() - t0)
            infos.append({"status": est.status})
            break
        if tracked:
            dq, info = law(q, s, s_goal, est)
        else:
            dq, info = np.zeros(len(q)), {"law_status": "hold"}
        dq, notes = _guard(np.asarray(dq, dtype=float), q, limits)
        if notes:
            # guard_clipped: the law asked for a step out of the limits (a law's failure the
            # guard hides, so the judge counts it).
            info = {**info, "clipped": True, "guard": "; ".join(notes),
                    "guard_clipped": _LIMIT_CLIP in notes}
        events += [{"step": t, **ev} for ev in info.get("constraint_events", ())]
        soft_for = soft_for + 1 if info.get("law_status") in _SOFT else 0
        active_steps.append(bool(info.get("n_active", 0)))
        times.append(time.perf_counter() - t0)
        infos.append({"status": est.status, **info})
        arm.command(dq)
        q = arm.read_joints()
        s = camera.read_features()
        so = read_obstacles()
        source.observe(q, s)
        for cb in callbacks:
            cb(t, q, s)
    if status == "converged" and events:
        status = "converged_after_violation"
        reason += (f"; but {len(events)} constraint event(s) on the way (first: "
                   f"{events[0]['constraint']} lost at step {events[0]['step']}, "
                   f"{events[0]['margin_px']:.3g} px from its limit before)")
    log.info("servo ended: %s after %d steps (%s)", status, len(errs) - 1, reason)
    return LoopResult(
        status=status,
        steps=len(errs) - 1,
        q=np.array(qs),
        s=np.array(ss),
        s_used=np.array(used),
        error_px=np.array(errs),
        replaced=np.array(reps),
        step_time=np.array(times),
        info=infos,
        reason=reason,
        constraint_events=events,
    )
