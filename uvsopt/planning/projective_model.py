"""A new obstacle's image predicted through the camera the memory implies: projective transfer.

The memories predict the image of every point they hold (the target's, the known obstacles'
vertices: at least 6 points, not coplanar) at any joints ``q`` they cover. The scene is still
(an eye-in-hand camera), so those predicted images are views of one rigid set of points: a
projective structure ``X_k`` (n, 4) of them (:func:`~uvsopt.projective.
projective_structure` of the memory's robust images at samples near the joints where the
obstacle was first seen) gives the camera at ``q`` by resection,

    P(q) = resect(X_k, s_known(q)),

a 3 x 4 matrix known up to the structure's projective frame, with no intrinsics or poses. A
vertex of the new obstacle is one more point ``X`` of that frame: it is triangulated from its
tracked images at the readings since it appeared, whose cameras are resected from the known
points tracked in the same readings. Its image anywhere the memory predicts is then

    s_new(q) = project(P(q), X),

with no linear extrapolation: its error is the memory's own error plus that of ``X`` (whose
depth comes from the parallax of the readings; it improves as the arm moves). A moving obstacle
adds its drift: for a point moving on a straight line at constant speed the homogeneous point
is linear in time in any projective frame, ``X(t) = X_0 + (t - t_c) D``, fitted with a ridge
pulling ``D`` toward zero (``settings.velocity_prior``).

:class:`ProjectiveObstacleModel` has the interface of
:class:`~uvsopt.planning.obstacle_model.ObstacleModel` (``observe``, ``predict_at``, ``free``,
``free_batch``, ``margin``, ``J``, ``velocity``), so the follower and the QP use either. Its
``J`` and ``velocity`` at the current reading are finite differences of ``s_new``. It needs the
same first spread of joint readings (the exploratory motion) before its first estimate.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import check_positive
from uvsopt.constraints import signed_distance_unchecked, signed_distances_batch
from uvsopt.errors import InputError
from uvsopt.planning.camera_field import (
    CameraField,
    CameraFieldSettings,
    LocalCamera,
    fit_camera_field,
)
from uvsopt.planning.obstacle_model import (
    ObstacleModel,
    ObstacleModelSettings,
    keep_distances,
    swept_polygon,
)
from uvsopt.planning.predictor import FeaturePredictor
from uvsopt.projective import project, projective_structure, resect, resect_batch

__all__ = ["FieldObstacleModel", "ProjectiveObstacleModel", "memory_known_points"]

Array = NDArray[np.float64]

#: Finite-difference step (rad) of the model's Jacobian at the current joints.
_FD_STEP = 1e-3
#: Reprojection residual (px) above which a reading of a vertex is left out of its
#: triangulation (a gross tracking error).
_GROSS_PX = 4.0
#: The drift's ridge weight per row is this times ``settings.velocity_prior`` (the rows are
#: unit-norm ray equations, the drift is per step: a far smaller scale than the linear
#: model's velocity prior).
_DRIFT_RIDGE = 1e-5
#: Random subsets tried for the known points' structure, and the reprojection error (px)
#: within which a view counts as explained by one.
_STRUCTURE_TRIALS = 20
_STRUCTURE_PX = 1.5
#: Readings used in a fit (the most recent).
_MAX_READINGS = 400
#: Beyond the support of the camera fitted around the current joints, the field model's
#: camera at joints q is the one fitted around q rounded to this grid (rad), fitted once.
_CELL_RAD = 0.2
#: The field model's camera is refitted around the current joints once they are this far
#: (rad) from its centre, or this many readings joined its samples.
_REFIT_RAD = 0.02
_REFIT_READINGS = 10


class ProjectiveObstacleModel(ObstacleModel):
    """Online estimate of one new obstacle's image by projective transfer (module notes).

    Parameters
    ----------
    n_joints : int
    n_vertices : int
        Tracked vertices of the new obstacle.
    known_batch : callable
        ``known_batch(Q (B, N)) -> (B, n, 2)``: the memory's predicted images of its ``n``
        known points (target first, then the obstacles with a memory), NaN where it predicts
        none.
    structure_views : callable
        ``structure_views(q (N,)) -> (K, n, 2)``: the memory's images of the known points at
        K joint vectors spread around ``q`` (the structure's views; NaN rows are dropped).
    settings : ObstacleModelSettings, optional
        ``k`` and ``prior_weight`` are not used (every reading enters the triangulation);
        predictions are used within ``trust_radius`` of the current joints (beyond: free, as
        for the linear model, so that re-plans stay local). The drift ``D`` is estimated
        once the readings span ``horizon_steps`` steps (before: zero).
    """

    def __init__(self, n_joints: int, n_vertices: int,
                 known_batch: Callable[[Array], Array],
                 structure_views: Callable[[Array], Array],
                 settings: ObstacleModelSettings | None = None) -> None:
        super().__init__(n_joints, n_vertices, settings)
        self.known_batch = known_batch
        self.structure_views = structure_views
        self.known: list[Array] = []
        self.X_known: Array | None = None
        #: Normalisation of the image (centre (2,), scale): y = (s - c) / scale.
        self.centre = np.zeros(2)
        self.scale = 1.0
        self.cams: list[Array | None] = []
        #: Each vertex's homogeneous point at ``t_ref`` (V, 4) and its drift per step (V, 4).
        self.X: Array | None = None
        self.D: Array | None = None
        #: RMS reprojection error (px) of the structure's views.
        self.structure_rms = float("nan")
        #: The reading minus the transfer at the current reading (2V,): the memory's local
        #: error, added to every prediction (so the prediction at the reading is the reading).
        self.offset = np.zeros(2 * n_vertices)

    # ----------------------------------------------------------------- readings
    def observe(self, t: int, q: Array, s: Array, known: Array | None = None) -> None:
        """Learn from the reading at step ``t``: ``s`` (2V,) the new obstacle's vertices,
        ``known`` (2n,) the known points tracked in the same reading (NaN allowed; None:
        the memory's prediction at ``q`` stands in)."""
        if self.t and t <= self.t[-1]:
            return
        s = np.asarray(s, float)
        if s.shape != (2 * self.n_vertices,):
            raise InputError(f"s must have shape ({2 * self.n_vertices},), got {s.shape}")
        if not np.isfinite(s).any():
            if self.ready:
                self.q_ref, self.t_ref = np.array(q, float), int(t)
                self._local(self.q_ref, self.t_ref)
            return
        self.t.append(int(t))
        self.q.append(np.array(q, float))
        self.s.append(s.copy())
        self.known.append(np.full(0, np.nan) if known is None else np.asarray(known, float))
        self.cams.append(None)
        if self.first_step is None:
            self.first_step = int(t)
        if self.seen_step is None and np.isfinite(s).all():
            self.seen_step = int(t)
        self.fit(q, t)

    def _structure(self, q: Array) -> bool:
        views = np.asarray(self.structure_views(np.asarray(q, float)), float)
        if views.ndim != 3 or views.shape[1] < 6:
            return False
        views = views[np.isfinite(views).all(axis=(1, 2))]
        if len(views) < 3:
            return False
        pts = views.reshape(-1, 2)
        self.centre = pts.mean(axis=0)
        self.scale = float(np.sqrt(np.mean(np.sum((pts - self.centre) ** 2, axis=1)))) or 1.0
        y = (views - self.centre) / self.scale
        # The memory's readings hold outliers (a point offset, two points swapped): the
        # structure of random subsets of views, kept by how many views it explains within
        # _STRUCTURE_PX (the views' cameras resected), then refitted on those.
        rng = np.random.default_rng(0)
        thr = _STRUCTURE_PX / self.scale
        best: NDArray[np.bool_] | None = None
        size = min(len(y), 8)
        for _ in range(_STRUCTURE_TRIALS):
            pick = rng.choice(len(y), size=size, replace=False)
            try:
                Xs, _, _ = projective_structure(y[pick], iterations=10)
            except InputError:
                continue
            r = np.sqrt(np.mean(np.sum((project(resect_batch(Xs, y), Xs) - y) ** 2, axis=2),
                                axis=1))
            inl = r <= thr
            if best is None or inl.sum() > best.sum():
                best = inl
        if best is None or best.sum() < 3:
            return False
        try:
            X, _, rms = projective_structure(y[best])
        except InputError:
            return False
        self.X_known = X
        self.structure_rms = rms * self.scale
        return True

    def _norm(self, s: Array) -> Array:
        return (np.asarray(s, float).reshape(-1, 2) - self.centre) / self.scale

    def _camera(self, i: int) -> Array | None:
        """The camera of reading ``i``: resected from the known points tracked then, the
        memory's prediction standing in for those not tracked."""
        if self.cams[i] is not None:
            return self.cams[i]
        assert self.X_known is not None
        n = len(self.X_known)
        y = np.full((n, 2), np.nan)
        k = self.known[i]
        if k.size == 2 * n:
            y = self._norm(k)
        rows = np.isfinite(y).all(axis=1)
        # Only a reading that tracked the known points gives a camera: the memory's
        # prediction of a point out of view is an extrapolation.
        P = resect(self.X_known[rows], y[rows]) if rows.sum() >= 6 else None
        self.cams[i] = P
        return P

    def fit(self, q: Array, t: int) -> bool:
        """Triangulate the vertices from every reading; False when the readings do not
        suffice yet (nothing changes)."""
        st = self.settings
        q = np.asarray(q, float)
        if self.J is None and self.spread() < 0.7 * st.delta:
            return False
        if self.X_known is None and not self._structure(q):
            return False
        n = len(self.q)
        rows = range(max(0, n - _MAX_READINGS), n)
        cams = {i: self._camera(i) for i in rows}
        V = self.n_vertices
        X = np.full((V, 4), np.nan) if self.X is None else self.X.copy()
        D = np.zeros((V, 4)) if self.D is None else self.D.copy()
        for v in range(V):
            use = [i for i in rows if cams[i] is not None
                   and np.isfinite(self.s[i][2 * v:2 * v + 2]).all()]
            if len(use) < 3:
                continue
            x0, d0 = self._triangulate_vertex(v, use, cams, t)
            if x0 is not None:
                X[v], D[v] = x0, d0
        if not np.isfinite(X).all():
            if self.X is None:
                return False
        self.X, self.D = X, D
        self.q_ref, self.t_ref = q.copy(), int(t)
        self._local(q, int(t))
        if self.a is None or not np.isfinite(self.a).all():
            return False
        self.fits += 1
        if self.ready_step is None:
            self.ready_step = int(t)
        return True

    def _triangulate_vertex(self, v: int, use: list[int], cams: dict[int, Array | None],
                            t: int) -> tuple[Array | None, Array]:
        st = self.settings
        Ps = np.array([cams[i] for i in use])                       # (n, 3, 4)
        y = np.array([self._norm(self.s[i][2 * v:2 * v + 2])[0] for i in use])  # (n, 2)
        tau = np.array([self.t[i] - t for i in use], float)
        A = np.concatenate([y[:, :1] * Ps[:, 2] - Ps[:, 0], y[:, 1:] * Ps[:, 2] - Ps[:, 1]])
        T = np.concatenate([tau, tau])
        A /= np.linalg.norm(A, axis=1, keepdims=True)
        keep = np.ones(len(A), dtype=bool)
        moving = st.velocity and float(np.ptp(tau)) >= max(st.horizon_steps, 1)
        x0: Array | None = None
        d0 = np.zeros(4)
        for _ in range(2):  # a fit, then one without the gross residuals
            Ak = A[keep]
            if moving:
                B = np.hstack([Ak, T[keep, None] * Ak])
                G = B.T @ B
                G[4:, 4:] += _DRIFT_RIDGE * st.velocity_prior * np.eye(4) * len(Ak)
            else:
                G = Ak.T @ Ak
            w, U = np.linalg.eigh(G)
            z = U[:, 0]
            x0 = z[:4]
            d0 = z[4:] if moving else np.zeros(4)
            Xt = x0[None] + tau[:, None] * d0[None]
            z3 = np.einsum("nij,nj->ni", Ps, Xt)
            with np.errstate(divide="ignore", invalid="ignore"):
                r = np.linalg.norm(z3[:, :2] / z3[:, 2:] - y, axis=1) * self.scale
            bad = ~(r <= max(_GROSS_PX, 4.0 * float(np.nanmedian(r))))
            new_keep = np.concatenate([~bad, ~bad])
            if new_keep.sum() < 6 or np.array_equal(new_keep, keep):
                break
            keep = new_keep
        norm = float(np.linalg.norm(x0)) if x0 is not None else 0.0
        if not norm > 0:
            return None, d0
        return x0 / norm, d0 / norm

    # ------------------------------------------------------------- prediction
    def _points(self, t: int) -> Array:
        assert self.X is not None and self.D is not None
        return self.X + (t - self.t_ref) * self.D

    def _predict_batch(self, Q: Array, t: int) -> Array:
        """Predicted vertices (B, V, 2) in pixels at joints Q (B, N), step t (NaN: none)."""
        B = len(Q)
        V = self.n_vertices
        out = np.full((B, V, 2), np.nan)
        if self.X is None or self.X_known is None or B == 0:
            return out
        out = self._transfer(Q, t)
        return out + self.offset.reshape(1, V, 2)

    def _transfer(self, Q: Array, t: int) -> Array:
        """:meth:`_predict_batch` without the offset."""
        B, V = len(Q), self.n_vertices
        out = np.full((B, V, 2), np.nan)
        P = self.cameras(Q)
        have = np.isfinite(P).all(axis=(1, 2))
        if have.any():
            out[have] = project(P[have], self._points(t)) * self.scale + self.centre
        return out

    def cameras(self, Q: Array) -> Array:
        """The cameras (B, 3, 4) at joints Q (B, N), resected from the memory's predicted
        images of the known points (NaN: fewer than 6 predicted)."""
        assert self.X_known is not None
        B = len(Q)
        P = np.full((B, 3, 4), np.nan)
        y = (np.asarray(self.known_batch(Q), float) - self.centre) / self.scale  # (B, n, 2)
        full = np.isfinite(y).all(axis=(1, 2))
        if full.any():
            P[full] = resect_batch(self.X_known, y[full])
        for b in np.flatnonzero(~full):
            rows = np.isfinite(y[b]).all(axis=1)
            if rows.sum() < 6:
                continue
            P1 = resect(self.X_known[rows], y[b][rows])
            if P1 is not None:
                P[b] = P1
        return P

    def _local(self, q: Array, t: int) -> None:
        """``a``, ``J`` and ``v`` at the current reading (finite differences)."""
        N, V = self.n_joints, self.n_vertices
        Q = np.vstack([q, q + _FD_STEP * np.eye(N)])
        Pq = self._transfer(Q, t).reshape(N + 1, 2 * V)
        a = Pq[0]
        if not np.isfinite(a).all():
            return
        if self.t and self.t[-1] == t:
            seen = np.isfinite(self.s[-1])
            self.offset = np.where(seen, self.s[-1] - a, self.offset)
        Pq = Pq + self.offset
        a = Pq[0]
        J = (Pq[1:] - a).T / _FD_STEP
        if self.settings.velocity and self.D is not None and np.any(self.D):
            v = self._predict_batch(q[None], t + 1).reshape(-1) - a
        else:
            v = np.zeros(2 * V)
        self.a = a
        self.J = np.where(np.isfinite(J), J, 0.0 if self.J is None else self.J)
        self.v = np.where(np.isfinite(v), v, 0.0)

    def predict_at(self, q: Array, t: int, *, clip: bool = True) -> Array:
        """Predicted vertices (2V,) at joints ``q`` and step ``t`` (NaN: no estimate, or the
        memory predicts nothing there)."""
        if not self.ready or self.q_ref is None:
            return np.full(2 * self.n_vertices, np.nan)
        q = np.asarray(q, float)
        if clip and float(np.linalg.norm(q - self.q_ref)) > self.settings.trust_radius:
            return np.full(2 * self.n_vertices, np.nan)
        return self._predict_batch(q[None], int(t))[0].reshape(-1)

    def _moving(self) -> bool:
        return bool(self.settings.velocity and self.settings.horizon_steps > 0
                    and np.any(self.velocity))

    def _polygon(self, q: Array, swept: bool) -> Array | None:
        poly = self.predict_at(q, self.t_ref)
        if not np.isfinite(poly).all():
            return None
        poly2 = poly.reshape(-1, 2)
        if swept and self._moving():
            H = self.settings.horizon_steps
            later = self.predict_at(q, self.t_ref + H)
            if np.isfinite(later).all():
                poly2 = swept_polygon(poly2, (later - poly) / H, H)
        return poly2

    def free(self, q: Array, s_target: Array, zeta: float, *, swept: bool = True) -> bool:
        """Whether the target image ``s_target`` (M,) at ``q`` keeps ``zeta`` px from the
        obstacle's predicted image (swept over the horizon for a moving one, unless
        ``swept`` is False); free where nothing is predicted."""
        poly = self._polygon(q, swept)
        if poly is None:
            return True
        pts = np.asarray(s_target, float).reshape(-1, 2)
        pts = pts[np.isfinite(pts).all(axis=1)]
        if not len(pts):
            return True
        return bool(np.all(signed_distance_unchecked(pts, poly).d >= zeta))

    def margin(self, q: Array, s_target: Array) -> float:
        """Smallest predicted signed distance (px) of the target image to the obstacle's
        image at ``q`` (inf: nothing predicted there)."""
        poly = self._polygon(q, True)
        pts = np.asarray(s_target, float).reshape(-1, 2)
        pts = pts[np.isfinite(pts).all(axis=1)]
        if poly is None or not len(pts):
            return float("inf")
        return float(np.min(signed_distance_unchecked(pts, poly).d))

    def free_states(self, q: Array, s_target: Array, zeta: Array | float) -> NDArray[np.bool_]:
        """:meth:`free` of ``B`` states (joints ``q`` (B, N), target images ``s_target``
        (B, M), safety distances ``zeta`` (B,) or one), the same verdicts from one batch of
        predictions: a still obstacle's polygons and their distances as :meth:`free` computes
        them, a moving one's swept image as the hull of its polygons now and ``horizon_steps``
        later (:func:`~uvsopt.planning.obstacle_model.hull_distances_batch`, to rounding;
        a hull with no interior is asked of :meth:`free`)."""
        q = np.asarray(q, float)
        s_target = np.asarray(s_target, float)
        B = q.shape[0]
        out = np.ones(B, dtype=bool)
        if B == 0 or not self.ready or self.q_ref is None:
            return out
        z = np.broadcast_to(np.asarray(zeta, float), (B,))
        inside = np.flatnonzero(np.linalg.norm(q - self.q_ref, axis=1)
                                <= self.settings.trust_radius)
        if not inside.size:
            return out
        poly = self._predict_batch(q[inside], self.t_ref)                  # (b, V, 2)
        have = np.isfinite(poly).all(axis=(1, 2))
        swept = np.zeros(inside.size, dtype=bool)
        later: Array | None = None
        if self._moving():
            later = self._predict_batch(q[inside], self.t_ref + self.settings.horizon_steps)
            swept = have & np.isfinite(later).all(axis=(1, 2))
        for these, moved in ((have & ~swept, None), (swept, later)):
            if not these.any():
                continue
            rows = inside[these]
            out[rows], proper = keep_distances(
                s_target[rows].reshape(rows.size, -1, 2), poly[these], z[rows],
                None if moved is None else moved[these])
            for k in np.flatnonzero(~proper):
                b = int(rows[k])
                out[b] = self.free(q[b], s_target[b], float(z[b]))
        return out

    def free_batch(self, q: Array, s_target: Array, zeta: Array | float) -> NDArray[np.bool_]:
        """:meth:`free` of ``B`` states at once: joints ``q`` (B, N), target images
        ``s_target`` (B, M), safety distances ``zeta`` (B,) or one (a moving obstacle's swept
        image: the hull's vertices chosen at the current joints, a screen)."""
        q = np.asarray(q, float)
        B = q.shape[0]
        out = np.ones(B, dtype=bool)
        if not self.ready or B == 0 or self.q_ref is None:
            return out
        V = self.n_vertices
        poly = self._predict_batch(q, self.t_ref)                   # (B, V, 2)
        far = np.linalg.norm(q - self.q_ref, axis=1) > self.settings.trust_radius
        poly[far] = np.nan
        if self._moving() and self.a is not None:
            H = self.settings.horizon_steps
            later = self._predict_batch(q, self.t_ref + H)
            both = np.concatenate([poly, later], axis=1)
            a = self.a.reshape(V, 2)
            ref = np.vstack([a, a + H * self.velocity.reshape(V, 2)])
            hull = swept_polygon(a, self.velocity, H)
            idx = [int(np.argmin(np.linalg.norm(ref - h, axis=1))) for h in hull]
            poly = both[:, idx]
        have = np.isfinite(poly).all(axis=(1, 2))
        if not have.any():
            return out
        pts = np.asarray(s_target, float)[have].reshape(int(have.sum()), -1, 2)
        d = signed_distances_batch(pts, poly[have])
        z = np.broadcast_to(np.asarray(zeta, float), (B,))[have]
        out[have] = np.where(np.isnan(d), True, d >= z[:, None]).all(axis=1)
        return out


class FieldObstacleModel(ProjectiveObstacleModel):
    """:class:`ProjectiveObstacleModel` whose camera at any joints is a polynomial of the
    joints fitted to the memory's samples' own readings of the known points, and to the
    readings since the obstacle appeared (:mod:`uvsopt.planning.camera_field`), not resected
    from the memory's predicted images.

    The polynomial is fitted around the current joints, again once they moved
    ``_REFIT_RAD`` from its centre or ``_REFIT_READINGS`` readings joined; beyond the fit's
    support, or where the samples fix none, the parent's camera is used.

    Parameters
    ----------
    n_joints, n_vertices, known_batch, structure_views, settings
        As for :class:`ProjectiveObstacleModel` (``known_batch`` gives the cameras where the
        field gives none).
    sample_q : ndarray, shape (P, N)
        The memory's joint readings.
    sample_readings : ndarray, shape (P, n, 2)
        Its readings of the known points (pixels, NaN: not tracked), the order of
        ``structure_views``.
    field : CameraFieldSettings, optional
    """

    def __init__(self, n_joints: int, n_vertices: int, known_batch: Callable[[Array], Array],
                 structure_views: Callable[[Array], Array], sample_q: Array,
                 sample_readings: Array, settings: ObstacleModelSettings | None = None,
                 field: CameraFieldSettings | None = None) -> None:
        super().__init__(n_joints, n_vertices, known_batch, structure_views, settings)
        self.sample_q = np.asarray(sample_q, float)
        self.sample_readings = np.asarray(sample_readings, float)
        self.field_settings = field if field is not None else CameraFieldSettings()
        self.field: CameraField | None = None
        #: The polynomial camera around the last centre (None: the samples fix none there).
        self.camera: LocalCamera | None = None
        self._centre_q: Array | None = None
        #: The own readings already added to the field, and at the last fit of the camera.
        self.field_readings = 0
        self._fit_readings = 0
        #: Cameras fitted around grid points (``_CELL_RAD``) beyond the current one's support.
        self._cells: dict[tuple[int, ...], LocalCamera | None] = {}

    def _structure(self, q: Array) -> bool:
        if not super()._structure(q):
            return False
        y = (self.sample_readings - self.centre) / self.scale
        self.field = fit_camera_field(self.X_known, self.sample_q, y, self.scale,
                                      self.field_settings)
        self.field_readings = 0
        self._cells = {}
        self._refit_camera(np.asarray(q, float), force=True)
        return True

    def _refit_camera(self, q: Array, force: bool = False) -> None:
        """Add the readings since the last call to the field's samples (their known points
        are views of the same structure, along the executed motion) and refit the camera
        around ``q`` when it is due."""
        assert self.field is not None
        n = len(self.known)
        new = [i for i in range(self.field_readings, n)
               if self.known[i].size == 2 * len(self.field.X)]
        self.field_readings = n
        if new:
            self.field.extend(np.array([self.q[i] for i in new]),
                              np.array([self._norm(self.known[i]) for i in new]))
        due = (force or self._centre_q is None
               or float(np.linalg.norm(q - self._centre_q)) > _REFIT_RAD
               or n - self._fit_readings >= _REFIT_READINGS)
        if due:
            self.camera = self.field.local(q)
            self._centre_q = q.copy()
            self._fit_readings = n

    def fit(self, q: Array, t: int) -> bool:
        if self.field is not None:
            self._refit_camera(np.asarray(q, float))
        return super().fit(q, t)

    def cameras(self, Q: Array) -> Array:
        """The polynomial camera at Q (B, N) within its fit's support; elsewhere the one
        fitted around the nearest point of a ``_CELL_RAD`` grid (fitted once, then kept);
        where neither covers a state, or the samples fix none, the parent's, resected from
        the memory's predicted images."""
        B = len(Q)
        P = np.full((B, 3, 4), np.nan)
        cam = self.camera
        inside = np.zeros(B, dtype=bool)
        if cam is not None:
            inside = np.linalg.norm(Q - cam.q_c, axis=1) <= cam.radius
            if inside.any():
                P[inside] = cam.cameras(Q[inside])
        if not inside.all() and self.field is not None:
            rest = np.flatnonzero(~inside)
            keys = np.round(Q[rest] / _CELL_RAD).astype(np.int64)
            cells, which = np.unique(keys, axis=0, return_inverse=True)
            for c, key in enumerate(cells):
                k = tuple(int(x) for x in key)
                if k not in self._cells:
                    self._cells[k] = self.field.local(np.asarray(key, float) * _CELL_RAD)
                local = self._cells[k]
                if local is None:
                    continue
                rows = rest[which.reshape(-1) == c]
                near = rows[np.linalg.norm(Q[rows] - local.q_c, axis=1) <= local.radius]
                if near.size:
                    P[near] = local.cameras(Q[near])
                    inside[near] = True
        if not inside.all():
            P[~inside] = super().cameras(Q[~inside])
        return P


def memory_known_points(predictor: FeaturePredictor, n_views: int
                        ) -> tuple[Callable[[Array], Array], Callable[[Array], Array]]:
    """The memory's images of its known points (the target's, then the known obstacles'
    vertices), the two callables :class:`ProjectiveObstacleModel` takes: ``known_batch(Q
    (B, N)) -> (B, n, 2)`` (NaN rows where nothing is predicted) and ``structure_views(q) ->
    (n_views, n, 2)``, the readings of ``n_views`` samples spread evenly among the
    ``10 n_views`` nearest ``q`` (with their outliers: the structure keeps the views a structure of
    random subsets of them explains best)."""
    check_positive(n_views, "n_views", integer=True)

    def known_batch(Q: Array) -> Array:
        f, _, ok = predictor.predict_batch_unchecked(np.asarray(Q, float))
        f = np.where(ok[:, None], f, np.nan)
        return f.reshape(len(f), -1, 2)

    def structure_views(q: Array) -> Array:
        near = predictor.nearest_samples(q, min(predictor.n_samples, 10 * n_views))
        idx = near[:: max(1, len(near) // n_views)][:n_views]
        s = predictor.readings[np.asarray(idx)]
        return s.reshape(len(s), -1, 2)

    return known_batch, structure_views
