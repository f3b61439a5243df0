"""The constrained QP step (:class:`uvsopt.control.qp.QPServo`) as a loop step law."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from uvsopt.constraints import border_distances, signed_distance_unchecked
from uvsopt.control.qp import QPServo
from uvsopt.control.sources import JacobianEstimate
from uvsopt.control.step import ConstraintEvent, StepReport

__all__ = ["FAR_AWAY", "QPLaw", "qp_law"]

Array = NDArray[np.float64]

#: Far outside any image: where an obstacle with no known vertex is put for the QP, so that
#: its constraints stay switched off (and the step's report says so).
FAR_AWAY = -1e6


class QPLaw:
    """The constrained QP step (:class:`uvsopt.control.qp.QPServo`) as a loop step law.

    Points the memory could not replace (still NaN) are held at their goal value, so they
    neither drive the step nor enter the QP as numbers. An obstacle with an unknown vertex is
    left out of the step (its constraints put far away) and listed in ``obstacles_unknown``.

    The step's report holds the QP's status, solve time, largest slack, the number and names of
    the binding constraints, and the smallest measured FOV and occlusion margins (px).

    It also holds ``constraint_events`` when the tracker has just lost a target point that has
    probably crossed the image border or gone behind an obstacle, which the controller cannot
    see otherwise (the lost point is replaced by the memory's prediction, from a Jacobian that
    may be what took it out). Where the lost point is now is estimated from the readings
    alone: the step's image motion, a similarity transform fitted to the points tracked in
    both readings, applied to its last position; an event when that estimate is less than half
    the safety distance (``zeta_fov / 2``, ``zeta_vov / 2``) from the border or the obstacle
    (a tracker loses a point only once it is out). A dropout elsewhere, and a loss of the whole
    frame (nothing to estimate the motion from), are not events (:class:`ConstraintEvent`).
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

    Parameters
    ----------
    servo : QPServo
        The QP, built for the target's and the obstacles' sizes.
    """

    def __init__(self, servo: QPServo) -> None:
        self.servo = servo
        self.names = np.asarray(servo.constraint_names)
        self.is_fov = np.asarray(servo.constraint_is_fov, bool)
        st = servo.settings
        self.near = np.where(self.is_fov, st.zeta_fov, st.zeta_vov)
        self.point_of = np.asarray(servo.constraint_point, np.intp)
        self.tol = float(getattr(st, "prediction_tol_px", 0.0))
        self.m_pts = servo.n_features // 2
        self.sizes = tuple(servo.obstacle_sizes)
        # Columns of every constraint in the per-point error vector [target (m), obstacle
        # vertices ...]: FOV rows use their point; an occlusion row its point and its obstacle.
        self.starts = (np.cumsum((self.m_pts, *self.sizes))[:-1] if self.sizes
                       else np.zeros(0, np.intp))
        self.obstacle_of = np.asarray(servo.constraint_obstacle, np.intp)
        self._vov = self.obstacle_of >= 0  # occlusion rows, and their obstacles
        self._vov_obstacle = self.obstacle_of[self._vov]
        # Which of a point's margins each constraint is: side 0-3 of FOV, 0 for occlusion.
        self.fov_side = np.maximum(np.asarray(servo.constraint_side, np.intp), 0)
        # What the last reading showed (constraint events) and the last step predicted (the
        # robust dampers' gradient errors).
        self.last: dict[str, Array] = {}
        self.track: dict[str, Any] = {"r": np.zeros(self.m_pts + sum(self.sizes))}

    def gradient_error(self, s: Array, est: JacobianEstimate) -> Array:
        """Per-constraint r (c,) from the last step's prediction errors (robust dampers)."""
        track = self.track
        pos = self._positions(s, est)
        track["now"] = (s, est, pos)  # (what :meth:`remember` keeps of this reading)
        r = 0.5 * track["r"]
        if "pos" in track:
            moved = (pos - track["pos"]) - track["pred"]
            err = np.sqrt((moved**2).sum(axis=1))
            ok = np.isfinite(err)
            new = np.maximum(err - self.tol, 0.0) / max(track["step"], 1e-2)
            r[ok] = np.maximum(r[ok], new[ok])
        track["r"] = r
        per_point = r[self.point_of]
        if self.sizes:
            worst = np.array([r[a:a + n].max()
                              for a, n in zip(self.starts, self.sizes, strict=True)])
            per_point[self._vov] += worst[self._vov_obstacle]
        return per_point

    @staticmethod
    def _positions(s: Array, est: JacobianEstimate) -> Array:
        """The reading's measured positions (points, then obstacle vertices; NaN if not)."""
        return np.concatenate([np.where(np.repeat(est.replaced, 2), np.nan, s),
                               *est.s_obstacles]).reshape(-1, 2)

    def remember(self, est: JacobianEstimate, s: Array, dq: Array) -> None:
        """Keep the step's measured positions and predicted motion for the next step."""
        track = self.track
        now = track.pop("now", None)
        track["pos"] = (now[2] if now is not None and now[0] is s and now[1] is est
                        else self._positions(s, est))
        J_all = np.vstack([est.J, *est.J_obstacles]) if est.J_obstacles else est.J
        track["pred"] = (J_all @ dq).reshape(-1, 2)
        track["step"] = float(np.abs(dq).sum())

    def events(self, s: Array, est: JacobianEstimate) -> tuple[ConstraintEvent, ...]:
        """Constraint events at this reading (see the class notes)."""
        last, point_of, obstacle_of, fov_side = (self.last, self.point_of, self.obstacle_of,
                                                 self.fov_side)
        # Measured points only (tracked and not labelled outliers): a mis-tracked reading
        # (E8's lost points read as (0, 0)) is neither a position to follow nor a motion.
        pts = np.where(np.repeat(np.asarray(est.replaced, bool), 2), np.nan, s).reshape(-1, 2)
        seen = np.isfinite(pts).all(axis=1)
        untracked = ~np.isfinite(s.reshape(-1, 2)).all(axis=1)
        out: tuple[ConstraintEvent, ...] = ()
        if "seen" in last and "margins" in last:
            lost = last["seen"] & untracked
            hit = lost[point_of] & np.isfinite(last["margins"])
            if hit.any():
                where = _follow_lost_points(last["points"], pts, lost)
                if where is not None:
                    now = _point_margins(where, self.servo.image_size, est.s_obstacles,
                                         self.m_pts)
                    slot = np.maximum(obstacle_of + 1, 0)
                    hit &= now[point_of, slot, fov_side] < 0.5 * self.near
                    out = tuple(
                        ConstraintEvent(str(self.names[i]), float(last["margins"][i]),
                                        float(now[point_of[i], slot[i], fov_side[i]]))
                        for i in np.flatnonzero(hit))
        last["seen"] = seen
        last["points"] = pts.copy()
        return out

    def __call__(self, q: Array, s: Array, s_goal: Array,
                 est: JacobianEstimate) -> tuple[Array, StepReport]:
        """The step ``dq`` (N,) at the reading ``(q, s)`` toward ``s_goal``, and its report."""
        found = self.events(s, est)
        if not est.ok:
            self.last.pop("margins", None)
            self.last.pop("seen", None)
            self.track.pop("pos", None)
            return np.zeros(len(q)), StepReport("no_jacobian", constraint_events=found)
        s_used = np.where(np.isfinite(est.s), est.s, s_goal)
        obstacles, J_obs, unknown = [], [], []
        for k, (so, Jo) in enumerate(zip(est.s_obstacles, est.J_obstacles, strict=True)):
            if np.isfinite(so).all() and np.isfinite(Jo).all():
                obstacles.append(so)
                J_obs.append(Jo)
            else:
                unknown.append(k)
                far = np.full(len(so), FAR_AWAY)
                far[0::2] += np.arange(len(so) // 2)  # distinct vertices, a valid polygon
                far[3::2] += np.arange(len(so) // 2 - 1) ** 2
                obstacles.append(far)
                J_obs.append(np.zeros_like(Jo))
        r = self.gradient_error(s, est) if self.tol > 0 else None
        # The step's inputs are the loop's own float arrays, of the servo's sizes: the QP's
        # unchecked path (its public step checks every argument, a third of its cost).
        res = self.servo.step_unchecked(np.asarray(q, float), s_used,
                                        np.asarray(s_goal, float), np.asarray(est.J, float),
                                        obstacles, J_obs, r,
                                        _drift(est.ds_obstacles, unknown, len(obstacles)))
        report = StepReport(
            law_status=res.status,
            qp_solve_time=res.solve_time,
            max_slack=float(np.max(res.slack)) if len(res.slack) else 0.0,
            n_active=int(np.count_nonzero(res.active)),
            active=tuple(self.names[res.active].tolist()),
            min_fov_margin_px=_real_margin(res.margins[self.is_fov]),
            min_occlusion_margin_px=_real_margin(res.margins[~self.is_fov]),
            max_tightening_px=(None if r is None
                               else float(np.max(res.tightening, initial=0.0))),
            obstacles_unknown=tuple(unknown),
            constraint_events=found,
        )
        if r is not None:
            self.remember(est, s, res.dq)
        # Margins of the points as servoed on (measured, or the memory's replacement).
        m = res.margins
        # (|m| < bound is False for NaN and inf: no separate finiteness test)
        self.last["margins"] = np.where(np.abs(m) < 0.5 * abs(FAR_AWAY), m, np.inf)
        return res.dq, report


def qp_law(servo: QPServo) -> QPLaw:
    """:class:`QPLaw` of ``servo`` (the name the loop's callers have used)."""
    return QPLaw(servo)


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
    width, height = image_size
    out = np.full((m, 1 + len(obstacles), 4), np.inf)
    u, v = points[:, 0], points[:, 1]
    out[:, 0] = border_distances(u, v, width, height)
    for k, so in enumerate(obstacles):
        poly = np.asarray(so, float).reshape(-1, 2)
        if np.isfinite(poly).all():
            d = signed_distance_unchecked(points, poly).d
            out[:, 1 + k, 0] = np.where(np.isfinite(d), d, np.inf)
    return out


def _drift(ds: Sequence[Array], unknown: list[int], n: int) -> list[Array] | None:
    """The obstacles' own image motion per step for the QP (None: no obstacle moves)."""
    if not ds or len(ds) != n:
        return None
    return [np.zeros_like(d) if k in unknown or not np.isfinite(d).all() else d
            for k, d in enumerate(ds)]


def _real_margin(x: Array) -> float:
    """Smallest margin, leaving out those of obstacles put far away; NaN if none."""
    # (the bound also leaves out NaN, so the smallest of what is left is smallest_margin's)
    x = x[np.abs(x) < 0.5 * abs(FAR_AWAY)]
    return float(x.min()) if x.size else float("nan")
