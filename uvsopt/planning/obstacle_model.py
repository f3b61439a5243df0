"""The image motion of an obstacle that has no memory, estimated online from its readings.

An obstacle that enters the view during a run is seen only as newly tracked vertices. Its
visual-motor model is fitted from the readings since it appeared: the joints ``q_i``, the step
``t_i`` and its vertices ``s_i`` (2V,), by the local affine model of dynamic UVS

    s(q, t) ~ a + J (q - q_c) + v (t - t_c)

around the current reading ``(q_c, t_c)``: ``J`` (2V, N) its visual-motor Jacobian and ``v``
(2V,) its own image motion per step (the ``ds/dt`` term; zero for a still obstacle). The fit
uses the ``k`` readings nearest in joint space, weighted by Huber's function of the residuals
(one reweighting), and is pulled toward the previous estimate by a ridge term (a batch Broyden
update: directions the recent motion did not excite keep what was learnt before).

A first estimate needs joint motion in every direction: until the readings' spread (the
smallest singular value of their centred joint vectors) reaches ``0.7 * delta`` the model is not
:attr:`ObstacleModel.ready`, and the follower makes the short exploratory motion of the source
(each joint ``+delta`` and back, ``2N`` steps; :func:`exploration_motions`).

Predictions are trusted within ``trust_radius`` (rad) of the current joints; beyond it the
model says nothing (:meth:`ObstacleModel.free` answers free there: the follower re-checks its
plan at every reading, and re-plans as the trust region moves along).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from uvsopt._validation import as_array, check_positive
from uvsopt.constraints import signed_distance_unchecked, signed_distances_batch
from uvsopt.errors import InputError

__all__ = ["ObstacleModel", "ObstacleModelSettings", "exploration_motions", "hull_distances_batch",
           "keep_distances", "swept_polygon"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class ObstacleModelSettings:
    """How a new obstacle's image motion is estimated.

    Attributes
    ----------
    k : int
        Readings (the last ones) of each local fit.
    delta : float
        Joint motion (rad) of the exploratory motions, and the spread a first fit needs.
    prior_weight : float
        Ridge weight (rad^2) pulling J toward its previous estimate.
    velocity : bool
        Estimate the obstacle's own image motion ``v`` (px per step); False: ``v = 0``.
    velocity_prior : float
        Ridge weight (steps^2) pulling ``v`` toward its previous estimate (zero at first).
    min_speed : float
        An estimated image velocity whose largest vertex speed is below this (px per step) is
        taken as zero (tracker noise, not motion).
    trust_radius : float
        Joint distance (rad) from the current joints within which predictions are used.
    horizon_steps : int
        A moving obstacle is checked over this many steps ahead (its swept image).
    """

    k: int = 25
    delta: float = 0.015
    prior_weight: float = 1e-3
    velocity: bool = True
    velocity_prior: float = 5.0
    min_speed: float = 0.15
    trust_radius: float = 0.2
    horizon_steps: int = 30

    def __post_init__(self) -> None:
        check_positive(self.k, "k", integer=True)
        if self.k < 3:
            raise InputError(f"k must be >= 3, got {self.k!r}")
        check_positive(self.delta, "delta")
        check_positive(self.prior_weight, "prior_weight")
        check_positive(self.velocity_prior, "velocity_prior")
        check_positive(self.trust_radius, "trust_radius")
        check_positive(self.horizon_steps, "horizon_steps", integer=True, allow_zero=True)


def exploration_motions(n_joints: int, delta: float) -> Array:
    """The exploratory joint steps (2N, N): each joint ``+delta`` then back (the source's)."""
    check_positive(n_joints, "n_joints", integer=True)
    check_positive(delta, "delta")
    out = np.zeros((2 * n_joints, n_joints))
    for j in range(n_joints):
        out[2 * j, j] = delta
        out[2 * j + 1, j] = -delta
    return out


def _cross(a: Array, b: Array) -> float:
    """The z component of the cross product of two 2-vectors."""
    return float(a[0] * b[1] - a[1] * b[0])


def swept_polygon(poly: Array, v: Array, steps: int) -> Array:
    """The convex hull (H, 2) of a polygon (V, 2) and of it moved by ``steps * v`` (2V,)."""
    if steps <= 0 or not np.any(v):
        return poly
    moved = poly + steps * np.asarray(v, float).reshape(-1, 2)
    pts = np.vstack([poly, moved])
    # Andrew's monotone chain.
    pts = pts[np.lexsort((pts[:, 1], pts[:, 0]))]

    def half(points: Array) -> list[Array]:
        out: list[Array] = []
        for p in points:
            while len(out) >= 2 and _cross(out[-1] - out[-2], p - out[-2]) <= 0:
                out.pop()
            out.append(p)
        return out

    lower, upper = half(pts), half(pts[::-1])
    hull = np.array(lower[:-1] + upper[:-1])
    return hull if len(hull) >= 3 else poly


def hull_distances_batch(pts: Array, cloud: Array) -> tuple[Array, NDArray[np.bool_]]:
    """Signed distances of ``B`` point sets to the convex hulls of ``B`` point clouds at once.

    ``d[b]`` is, to rounding, ``signed_distance_unchecked(pts[b], swept)`` of the hull
    ``swept`` that :func:`swept_polygon` builds from the same cloud (its polygon and its
    shifted copy): the distance to the nearest hull edge, negative inside. A hull edge is an
    ordered pair ``(i, j)`` of cloud points with every other point on its left or on it;
    the boundary is the union of those edges (collinear points add edges on the same line,
    not other boundary), and a point is inside when it is strictly left of every one.

    Parameters
    ----------
    pts : ndarray, shape (B, m, 2)
        Image points; a NaN row gives a NaN distance.
    cloud : ndarray, shape (B, C, 2)
        The hulls' points, finite.

    Returns
    -------
    d : ndarray, shape (B, m)
    proper : ndarray of bool, shape (B,)
        Whether the hull has an interior (three points not on one line); where it has none,
        ``d`` is not to be used (:func:`swept_polygon` then keeps the polygon itself).
    """
    C = cloud.shape[1]
    i, j = np.nonzero(~np.eye(C, dtype=bool))                    # every ordered pair (E,)
    A, E = cloud[:, i], cloud[:, j] - cloud[:, i]                # (B, E, 2)
    rel = cloud[:, None, :, :] - A[:, :, None, :]                # (B, E, C, 2)
    cross = E[..., 0, None] * rel[..., 1] - E[..., 1, None] * rel[..., 0]  # (B, E, C)
    edge = (cross >= 0.0).all(axis=2)                            # (B, E)
    proper = (edge[..., None] & (cross > 0.0)).any(axis=(1, 2))
    L2 = (E * E).sum(axis=2)
    inv_L2 = np.divide(1.0, L2, out=np.zeros_like(L2), where=L2 > 0)
    w = pts[:, :, None, :] - A[:, None, :, :]                    # (B, m, E, 2)
    tt = np.clip((w * E[:, None]).sum(axis=3) * inv_L2[:, None], 0.0, 1.0)
    dd = w - tt[..., None] * E[:, None]
    r2 = np.where(edge[:, None], (dd * dd).sum(axis=3), np.inf)  # (B, m, E)
    r = np.sqrt(r2.min(axis=2))
    side = E[:, None, :, 0] * w[..., 1] - E[:, None, :, 1] * w[..., 0]
    inside = np.where(edge[:, None], side > 0.0, True).all(axis=2)
    return np.where(inside, -r, r), proper


def keep_distances(pts: Array, poly: Array, zeta: Array,
                   moved: Array | None = None) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Whether each of ``B`` point sets keeps its safety distance from its polygon.

    ``pts`` (B, m, 2) image points (a NaN row counts as kept), ``poly`` (B, V, 2) polygons,
    ``zeta`` (B,) px. With ``moved`` (B, V', 2), each polygon's swept image, the convex hull of
    it and ``moved`` (:func:`hull_distances_batch`), is what must be kept from. Returns the
    verdicts (B,) and whether each swept image has an interior (all True without ``moved``;
    where False, the verdict is not to be used).
    """
    if moved is None:
        d = signed_distances_batch(pts, poly)
        proper = np.ones(len(pts), dtype=bool)
    else:
        d, proper = hull_distances_batch(pts, np.concatenate([poly, moved], axis=1))
    return np.where(np.isnan(d), True, d >= zeta[:, None]).all(axis=1), proper


class ObstacleModel:
    """Online estimate of one new obstacle's image (see the module notes).

    Parameters
    ----------
    n_joints : int
    n_vertices : int
        Tracked vertices of the obstacle.
    settings : ObstacleModelSettings, optional
    """

    def __init__(self, n_joints: int, n_vertices: int,
                 settings: ObstacleModelSettings | None = None) -> None:
        self.settings = settings if settings is not None else ObstacleModelSettings()
        self.n_joints = int(check_positive(n_joints, "n_joints", integer=True))
        self.n_vertices = int(check_positive(n_vertices, "n_vertices", integer=True))
        self.t: list[int] = []
        self.q: list[Array] = []
        self.s: list[Array] = []
        self.J: Array | None = None
        self.v = np.zeros(2 * self.n_vertices)
        self.a: Array | None = None
        self.q_ref: Array | None = None
        self.t_ref = 0
        #: First step with a tracked vertex / with all of them (None: not yet).
        self.first_step: int | None = None
        self.seen_step: int | None = None
        #: Step of the first usable estimate (None: not yet).
        self.ready_step: int | None = None
        self.fits = 0

    @property
    def ready(self) -> bool:
        """Whether there is an estimate to predict with."""
        return self.J is not None and self.a is not None

    @property
    def seen(self) -> bool:
        """Whether all vertices have been tracked in one reading."""
        return self.seen_step is not None

    @property
    def sweeps(self) -> bool:
        """Whether :meth:`free` checks a swept image (a moving obstacle: ``ds/dt`` estimated,
        a horizon, a velocity above ``min_speed``); otherwise :meth:`free_batch` gives
        :meth:`free`'s verdicts, batched."""
        return bool(self.settings.velocity and self.settings.horizon_steps > 0
                    and np.any(self.velocity))

    @property
    def velocity(self) -> Array:
        """The image velocity (2V,) px per step used: zero below ``min_speed``."""
        speed = np.sqrt((self.v.reshape(-1, 2) ** 2).sum(axis=1)).max(initial=0.0)
        return self.v if speed >= self.settings.min_speed else np.zeros_like(self.v)

    def observe(self, t: int, q: Array, s: Array) -> None:
        """Learn from the reading at step ``t`` (a repeated step is ignored)."""
        if self.t and t <= self.t[-1]:
            return
        s = np.asarray(s, float)
        if s.shape != (2 * self.n_vertices,):
            raise InputError(f"s must have shape ({2 * self.n_vertices},), got {s.shape}")
        seen = np.isfinite(s)
        if not seen.any():
            if self.ready:
                self.q_ref, self.t_ref = np.array(q, float), int(t)
                self.a = self.predict_at(self.q_ref, self.t_ref, clip=False)
            return
        self.t.append(int(t))
        self.q.append(np.array(q, float))
        self.s.append(s.copy())
        if self.first_step is None:
            self.first_step = int(t)
        if self.seen_step is None and seen.all():
            self.seen_step = int(t)
        self.fit(q, t)

    def spread(self, rows: NDArray[np.intp] | None = None) -> float:
        """Smallest singular value (rad) of the centred joint readings of a fit."""
        if not self.q:
            return 0.0
        Q = np.array(self.q) if rows is None else np.array(self.q)[rows]
        if len(Q) < 2:
            return 0.0
        sv = np.linalg.svd(Q - Q.mean(axis=0), compute_uv=False)
        return float(sv[-1]) if len(sv) == self.n_joints else 0.0

    def needs_exploration(self) -> bool:
        """Whether all vertices are seen but the readings cannot give a first estimate."""
        return self.seen and not self.ready

    def _rows(self, q: Array) -> NDArray[np.intp]:
        """The last ``k`` readings: local in joint space (the arm moves a little per step) and
        in time (a moving obstacle's velocity may change)."""
        n = len(self.q)
        return np.arange(max(0, n - self.settings.k), n)

    def fit(self, q: Array, t: int) -> bool:
        """Refit around ``(q, t)``; False when the readings do not suffice (nothing changes)."""
        st = self.settings
        q = np.asarray(q, float)
        rows = self._rows(q)
        if self.J is None and self.spread(rows) < 0.7 * st.delta:
            return False
        Q = np.array(self.q)[rows] - q
        T = (np.array(self.t)[rows] - t).astype(float)
        S = np.array(self.s)[rows]
        N, P = self.n_joints, 2 * self.n_vertices
        cols = [np.ones(len(rows)), *Q.T] + ([T] if st.velocity else [])
        X = np.column_stack(cols)
        lam = np.r_[0.0, np.full(N, st.prior_weight), [st.velocity_prior] if st.velocity else []]
        J_prev = self.J if self.J is not None else np.zeros((P, N))
        # A first fit is not pulled toward zero: its spread was checked instead.
        if self.J is None:
            lam[1:] = 1e-9
        prior = np.column_stack([np.zeros(P), J_prev, *([self.v] if st.velocity else [])])
        ok = np.isfinite(S)                                    # (n, P)
        enough = ok.sum(axis=0) >= N + 2
        all_seen = bool(ok.all())
        W = ok.astype(float)                                   # (n, P) weights, 0 = unseen
        Y = np.where(ok, S, 0.0)
        beta = prior.copy()
        L = np.diag(lam)
        for _ in range(2):  # least squares, then one Huber reweighting (all coordinates at once)
            XW = W.T[:, :, None] * X[None]                      # (P, n, k)
            A = XW.transpose(0, 2, 1) @ X + L
            b = (XW * Y.T[:, :, None]).sum(axis=1) + prior * lam
            beta = np.linalg.solve(A[enough], b[enough][..., None])[..., 0]
            full = prior.copy()
            full[enough] = beta
            beta = full
            R = np.where(ok, Y - X @ beta.T, np.nan)
            median = np.median if all_seen else np.nanmedian
            with warnings.catch_warnings():  # a vertex never seen here: its column is all NaN
                warnings.simplefilter("ignore", RuntimeWarning)
                med = median(R, axis=0)
                # (a floor of a pixel: exact readings must not make every residual an outlier)
                scale = np.maximum(1.4826 * median(np.abs(R - med), axis=0), 1.0)
            U = np.abs(np.nan_to_num(R)) / (1.345 * scale)
            W = np.where(ok, np.where(U <= 1.0, 1.0, 1.0 / np.maximum(U, 1e-12)), 0.0)
        a = np.where(enough, beta[:, 0], np.nan)
        J = np.where(enough[:, None], beta[:, 1:N + 1], J_prev)
        v = np.where(enough, beta[:, N + 1], self.v) if st.velocity else self.v.copy()
        if not np.isfinite(a).all():
            if self.a is None:
                return False
            # Vertices unseen near here: carried by the previous estimate.
            prev = self.predict_at(q, t, clip=False)
            a = np.where(np.isfinite(a), a, prev)
        self.a, self.J, self.v = a, J, v
        self.q_ref, self.t_ref = q.copy(), int(t)
        self.fits += 1
        if self.ready_step is None:
            self.ready_step = int(t)
        return True

    def predict_at(self, q: Array, t: int, *, clip: bool = True) -> Array:
        """Predicted vertices (2V,) at joints ``q`` and step ``t`` (NaN: no estimate, or beyond
        the trust radius when ``clip``)."""
        if not self.ready or self.q_ref is None or self.a is None or self.J is None:
            return np.full(2 * self.n_vertices, np.nan)
        dq = np.asarray(q, float) - self.q_ref
        if clip and float(np.linalg.norm(dq)) > self.settings.trust_radius:
            return np.full(2 * self.n_vertices, np.nan)
        return self.a + self.J @ dq + self.velocity * (t - self.t_ref)

    def current(self, s: Array) -> Array:
        """The reading ``s`` (2V,) with its untracked vertices predicted (NaN: no estimate)."""
        s = np.asarray(s, float)
        if np.isfinite(s).all() or not self.ready or self.a is None:
            return s.copy()
        return np.where(np.isfinite(s), s, self.a)

    def free(self, q: Array, s_target: Array, zeta: float, *, swept: bool = True) -> bool:
        """Whether the target image ``s_target`` (M,) at ``q`` keeps ``zeta`` px from the
        obstacle's predicted image (swept over the horizon for a moving one, unless ``swept``
        is False); free beyond the trust radius or without an estimate."""
        poly = self.predict_at(q, self.t_ref)
        if not np.isfinite(poly).all():
            return True
        poly2 = swept_polygon(poly.reshape(-1, 2), self.velocity,
                              self.settings.horizon_steps
                              if self.settings.velocity and swept else 0)
        pts = np.asarray(s_target, float).reshape(-1, 2)
        pts = pts[np.isfinite(pts).all(axis=1)]
        if not len(pts):
            return True
        d = signed_distance_unchecked(pts, poly2).d
        return bool(np.all(d >= zeta))

    def free_batch(self, q: Array, s_target: Array, zeta: Array | float) -> NDArray[np.bool_]:
        """:meth:`free` of ``B`` states at once: joints ``q`` (B, N), target images
        ``s_target`` (B, M), safety distances ``zeta`` (B,) or one. A moving obstacle's swept
        image is the hull of the polygon and its shifted copy taken at the fit's joints, its
        vertices then moved with each state's (a screen: :meth:`free` is exact)."""
        q = np.asarray(q, float)
        B = q.shape[0]
        out = np.ones(B, dtype=bool)
        if not self.ready or self.q_ref is None or self.a is None or self.J is None:
            return out
        dq = q - self.q_ref
        inside = np.linalg.norm(dq, axis=1) <= self.settings.trust_radius
        if not inside.any():
            return out
        V = self.n_vertices
        poly = (self.a[None] + dq[inside] @ self.J.T).reshape(-1, V, 2)
        steps = self.settings.horizon_steps if self.settings.velocity else 0
        vel = self.velocity
        if steps > 0 and np.any(vel):
            moved = poly + steps * vel.reshape(1, V, 2)
            both = np.concatenate([poly, moved], axis=1)            # (b, 2V, 2)
            ref = np.vstack([self.a.reshape(V, 2), self.a.reshape(V, 2) + steps
                             * vel.reshape(V, 2)])
            hull = swept_polygon(self.a.reshape(V, 2), vel, steps)
            idx = [int(np.argmin(np.linalg.norm(ref - h, axis=1))) for h in hull]
            poly = both[:, idx]
        pts = np.asarray(s_target, float)[inside].reshape(int(inside.sum()), -1, 2)
        d = signed_distances_batch(pts, poly)
        z = np.broadcast_to(np.asarray(zeta, float), (B,))[inside]
        ok = np.where(np.isnan(d), True, d >= z[:, None]).all(axis=1)
        out[inside] = ok
        return out

    def free_states(self, q: Array, s_target: Array, zeta: Array | float) -> NDArray[np.bool_]:
        """:meth:`free` of ``B`` states (joints ``q`` (B, N), target images ``s_target``
        (B, M), safety distances ``zeta`` (B,) or one), the same verdicts: a still
        obstacle's polygons as :meth:`free` predicts them and their distances in one batch
        (bit for bit), a moving one's swept image as the hull of its polygon and the moved
        copy at each state (:func:`hull_distances_batch`, to rounding). A model
        whose class has its own :meth:`free` is asked state by state, as is a state whose
        swept image has no interior."""
        q = np.asarray(q, float)
        s_target = np.asarray(s_target, float)
        B = q.shape[0]
        z = np.broadcast_to(np.asarray(zeta, float), (B,))
        if type(self).free is not ObstacleModel.free:
            return np.array([self.free(q[b], s_target[b], float(z[b])) for b in range(B)],
                            dtype=bool)
        out = np.ones(B, dtype=bool)
        if B == 0 or not self.ready or self.q_ref is None or self.a is None or self.J is None:
            return out
        dq = q - self.q_ref
        inside = np.flatnonzero(
            [float(np.linalg.norm(x)) <= self.settings.trust_radius for x in dq])
        if not inside.size:
            return out
        V = self.n_vertices
        # Each polygon as predict_at computes it (the same products, bit for bit).
        poly = np.array([self.a + self.J @ dq[b] for b in inside]).reshape(-1, V, 2)
        moved = (poly + self.settings.horizon_steps * self.velocity.reshape(1, V, 2)
                 if self.sweeps else None)
        out[inside], proper = keep_distances(s_target[inside].reshape(inside.size, -1, 2),
                                             poly, z[inside], moved)
        for k in np.flatnonzero(~proper):
            b = int(inside[k])
            out[b] = self.free(q[b], s_target[b], float(z[b]))
        return out

    def margin(self, q: Array, s_target: Array) -> float:
        """Smallest predicted signed distance (px) of the target image to the obstacle's image
        at ``q`` (inf: nothing predicted there)."""
        poly = self.predict_at(q, self.t_ref)
        pts = np.asarray(s_target, float).reshape(-1, 2)
        pts = pts[np.isfinite(pts).all(axis=1)]
        if not np.isfinite(poly).all() or not len(pts):
            return float("inf")
        poly2 = swept_polygon(poly.reshape(-1, 2), self.velocity,
                              self.settings.horizon_steps if self.settings.velocity else 0)
        return float(np.min(signed_distance_unchecked(pts, poly2).d))


def check_vertices(s: object, n_vertices: int) -> Array:
    """A reading of the obstacle's vertices as a float array (2V,), NaN allowed."""
    return as_array(s, "s_obstacle", shape=(2 * n_vertices,), allow_nan=True)
