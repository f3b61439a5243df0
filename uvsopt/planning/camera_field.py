"""The camera at any joints, interpolated from cameras resected at the memory's samples.

Every stored sample ``j`` of the memory holds readings ``y_j`` (n, 2) of the known points (the
target's, the known obstacles' vertices), whose projective structure ``X`` (n, 4) is fixed
once. Each sample's camera is resected from its own readings, robustly (the memory's readings
hold outliers: a point offset, lost or slid onto another):

    P_j = resect(X[inliers], y_j[inliers]),

the points whose reprojection residual exceeds ``resect_px`` left out one at a time (the one
whose removal explains the rest best), a sample with fewer than 6 consistent points skipped.
The camera ``K [R(q) | t(q)]``, in any fixed projective frame, has entries that are smooth
functions of the joints, so the camera at ``q`` is a local regression of the samples'
cameras (unit Frobenius norm, signs made consistent with the nearest one) on ``q_j - q``:

    vec P(q) = beta_0,   vec P_j ~ beta_0 + B (q_j - q) [+ quadratic terms],

weighted by a tricube kernel over the ``k`` nearest samples with a camera, once refitted
without the samples whose camera the fit misses by more than ``reject_px`` (reprojection of
the known points). Only the camera's entries are interpolated; the perspective division is
not linearised. Everything comes from readings: the samples' joints and images.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from uvsopt._validation import check_positive
from uvsopt.errors import InputError

__all__ = ["CameraField", "CameraFieldSettings", "fit_camera_field", "robust_resect_batch"]

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: Ridge (relative to the kernel weights' sum) on the slope terms of the local regression.
_RIDGE = 1e-9


@dataclass(frozen=True)
class CameraFieldSettings:
    """How the camera at any joints is interpolated from the samples' cameras.

    Attributes
    ----------
    k : int
        Nearest samples (with a camera) of each local regression.
    degree : int
        1: linear in ``q_j - q``; 2: with the quadratic terms too.
    resect_px : float
        A sample's point whose reprojection residual exceeds this (px) is an outlier of its
        resection.
    reject_px : float
        A sample whose camera the local fit misses by more than this (px, RMS reprojection of
        the known points; or 3 times the median miss, if larger) is left out of the refit.
    """

    k: int = 120
    degree: int = 2
    resect_px: float = 3.0
    reject_px: float = 3.0
    joint: bool = True
    min_gap: float = 50.0

    def __post_init__(self) -> None:
        check_positive(self.k, "k", integer=True)
        if self.degree not in (1, 2):
            raise InputError(f"degree must be 1 or 2, got {self.degree!r}")
        check_positive(self.resect_px, "resect_px")
        check_positive(self.reject_px, "reject_px")
        check_positive(self.k, "k", integer=True)


def _dlt_batch(X: Array, y: Array, mask: BoolArray) -> Array:
    """DLT cameras (B, 3, 4), unit norm, of points X (n, 4) seen at y (B, n, 2), only the
    points of ``mask`` (B, n) used; NaN where fewer than 6 or a degenerate set."""
    B, n = mask.shape
    A = np.zeros((B, 2 * n, 12))
    yy = np.where(mask[..., None], y, 0.0)
    m = mask[..., None].astype(float)
    A[:, 0::2, 0:4] = m * X
    A[:, 0::2, 8:12] = -yy[:, :, :1] * X * m
    A[:, 1::2, 4:8] = m * X
    A[:, 1::2, 8:12] = -yy[:, :, 1:2] * X * m
    _, sv, Vt = np.linalg.svd(A, full_matrices=False)
    P = Vt[:, -1].reshape(B, 3, 4)
    bad = (mask.sum(axis=1) < 6) | ~(sv[:, -2] > 1e-9 * sv[:, 0])
    P[bad] = np.nan
    return P


def _residuals(P: Array, X: Array, y: Array) -> Array:
    """Reprojection distances (B, n) of X (n, 4) by cameras P (B, 3, 4) to y (B, n, 2)."""
    z = np.einsum("bij,nj->bni", P, X)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.linalg.norm(z[..., :2] / z[..., 2:] - y, axis=2)


def robust_resect_batch(X: Array, y: Array, tol: float, max_drop: int = 2
                        ) -> tuple[Array, BoolArray]:
    """Cameras of B views of the same points, each robust to a few wrong points.

    Parameters
    ----------
    X : ndarray, shape (n, 4)
        The points (n >= 6, not coplanar).
    y : ndarray, shape (B, n, 2)
        Their images in each view (NaN: not seen), in X's image coordinates.
    tol : float
        Reprojection residual (y's units) above which a point is an outlier of its view.
    max_drop : int
        Points at most left out of one view.

    Returns
    -------
    P : ndarray, shape (B, 3, 4)
        The cameras (unit Frobenius norm); NaN for a view with no camera consistent with 6
        or more of its points within ``tol``.
    inliers : ndarray of bool, shape (B, n)
        The points each camera was resected from.
    """
    X = np.asarray(X, float)
    y = np.asarray(y, float)
    if X.ndim != 2 or X.shape[1] != 4 or y.ndim != 3 or y.shape[1:] != (len(X), 2):
        raise InputError(f"X must be (n, 4) and y (B, n, 2), got {X.shape} and {y.shape}")
    B, n = y.shape[:2]
    mask = np.isfinite(y).all(axis=2)
    P = _dlt_batch(X, y, mask)
    good = np.zeros(B, dtype=bool)
    for _ in range(max_drop + 1):
        r = np.where(mask, _residuals(P, X, y), 0.0)
        good = np.isfinite(P).all(axis=(1, 2)) & (r.max(axis=1) <= tol)
        todo = np.flatnonzero(~good & (mask.sum(axis=1) > 6))
        if not todo.size:
            break
        # Each tracked point left out in turn; the subset whose camera fits the rest best.
        sub = mask[todo][:, None, :] & ~np.eye(n, dtype=bool)[None]      # (b, n, n)
        Ps = _dlt_batch(X, np.repeat(y[todo], n, axis=0), sub.reshape(-1, n))
        rs = _residuals(Ps, X, np.repeat(y[todo], n, axis=0)).reshape(len(todo), n, n)
        worst = np.where(sub, rs, 0.0).max(axis=2)
        worst[~mask[todo]] = np.inf
        worst[~np.isfinite(worst)] = np.inf
        pick = np.argmin(worst, axis=1)
        ok = np.isfinite(worst[np.arange(len(todo)), pick])
        rows = todo[ok]
        mask[rows, pick[ok]] = False
        P[rows] = Ps.reshape(len(todo), n, 3, 4)[np.flatnonzero(ok), pick[ok]]
    P = P.copy()
    P[~good] = np.nan
    mask[~good] = False
    return P, mask


def _design(dq: Array, degree: int) -> Array:
    """Regressors (..., 1 + N [+ N (N + 1) / 2]) of joint offsets dq (..., N)."""
    one = np.ones(dq.shape[:-1] + (1,))
    if degree == 1:
        return np.concatenate([one, dq], axis=-1)
    N = dq.shape[-1]
    iu, ju = np.triu_indices(N)
    return np.concatenate([one, dq, dq[..., iu] * dq[..., ju]], axis=-1)


@dataclass
class CameraField:
    """Cameras resected at the memory's samples and their local regression (module notes).

    Built by :func:`fit_camera_field`. Image coordinates are those of ``X`` (the caller's
    normalised ones: ``y = (s - centre) / scale``); ``scale`` turns them into pixels for the
    thresholds.
    """

    X: Array
    q: Array
    cameras: Array
    inliers: BoolArray
    y: Array
    M: Array
    scale: float
    radius: float
    settings: CameraFieldSettings
    tree: cKDTree

    @property
    def n_cameras(self) -> int:
        """Samples with a camera."""
        return len(self.q)

    def cameras_at(self, Q: Array) -> Array:
        """The interpolated cameras (B, 3, 4) at joints Q (B, N); NaN where no sample with a
        camera lies within ``radius`` or too few are near to fit."""
        if self.settings.joint:
            return self._cameras_joint(np.atleast_2d(np.asarray(Q, float)))
        Q = np.atleast_2d(np.asarray(Q, float))
        B, N = Q.shape
        out = np.full((B, 3, 4), np.nan)
        st = self.settings
        n_terms = _design(np.zeros(N), st.degree).size
        k = min(st.k, self.n_cameras)
        if B == 0 or k < n_terms + 2:
            return out
        d, idx = self.tree.query(Q, k=k)
        d, idx = d.reshape(B, k), idx.reshape(B, k)
        inside = d[:, 0] <= self.radius
        if not inside.any():
            return out
        d, idx, Qi = d[inside], idx[inside], Q[inside]
        Pj = self.cameras[idx].reshape(len(idx), k, 12)
        # Signs consistent with the nearest sample's camera (the norm is already 1).
        sgn = np.sign(np.einsum("bkc,bc->bk", Pj, Pj[:, 0]))
        Pj = Pj * np.where(sgn == 0, 1.0, sgn)[..., None]
        h = d[:, -1:] * (1.0 + 1e-6) + 1e-12
        w = (1.0 - (d / h) ** 3) ** 3                                   # (b, k)
        Phi = _design(self.q[idx] - Qi[:, None, :], st.degree)          # (b, k, T)
        beta = self._solve(Phi, Pj, w)
        # The samples the fit misses (a camera resected from a wrong point set): out, refit.
        fit_j = np.einsum("bkt,btc->bkc", Phi, beta).reshape(-1, 3, 4)
        miss = self._miss(fit_j, Pj.reshape(-1, 3, 4)).reshape(len(idx), k)
        thr = np.maximum(st.reject_px / self.scale, 3.0 * np.nanmedian(miss, axis=1))
        w2 = np.where(miss <= thr[:, None], w, 0.0)
        redo = (w2 > 0).sum(axis=1) >= n_terms + 2
        if redo.any():
            beta[redo] = self._solve(Phi[redo], Pj[redo], w2[redo])
        P = beta[:, 0].reshape(-1, 3, 4)
        P /= np.linalg.norm(P.reshape(len(P), -1), axis=1)[:, None, None]
        out[inside] = P
        return out

    def _cameras_joint(self, Q: Array) -> Array:
        B, N = Q.shape
        out = np.full((B, 3, 4), np.nan)
        st = self.settings
        T = _design(np.zeros(N), st.degree).size
        k = min(st.k, self.n_cameras)
        if B == 0 or k < T + 2:
            return out
        d, idx = self.tree.query(Q, k=k)
        d, idx = d.reshape(B, k), idx.reshape(B, k)
        inside = d[:, 0] <= self.radius
        if not inside.any():
            return out
        d, idx, Qi = d[inside], idx[inside], Q[inside]
        h = d[:, -1:] * (1.0 + 1e-6) + 1e-12
        w = (1.0 - (d / h) ** 3) ** 3
        Phi = _design(self.q[idx] - Qi[:, None, :], st.degree)          # (b, k, T)
        Mj = self.M[idx]                                                # (b, k, 12, 12)
        beta, gap = self._joint_solve(Phi, Mj, w)                       # (b, T, 12)
        yj, mj = self.y[idx], self.inliers[idx]
        rms = self._sample_rms(Phi, beta, yj, mj)
        # The samples the field misses by far (a wrong point in a reading): out, refit.
        thr = np.maximum(st.reject_px / self.scale, 3.0 * np.median(rms, axis=1))
        w2 = np.where(rms <= thr[:, None], w, 0.0)
        redo = (w2 > 0).sum(axis=1) >= T + 2
        if redo.any():
            beta[redo], gap[redo] = self._joint_solve(Phi[redo], Mj[redo], w2[redo])
            rms[redo] = self._sample_rms(Phi[redo], beta[redo], yj[redo], mj[redo])
        # A camera the neighbours do not fix (too few of them see points off the target's
        # plane: a near-null second direction), or one that does not explain them: none.
        with np.errstate(invalid="ignore"):
            fit = (w2 * np.where(np.isfinite(rms), rms, 0.0)).sum(axis=1) / w2.sum(axis=1)
        good = (gap >= st.min_gap) & (fit * self.scale <= st.reject_px)
        P = beta[:, 0].reshape(-1, 3, 4)
        P[~good] = np.nan
        out[inside] = P
        return out

    def _sample_rms(self, Phi: Array, beta: Array, yj: Array, mj: BoolArray) -> Array:
        """RMS reprojection residual (b, k) of each sample's points under the field."""
        b, k = Phi.shape[:2]
        Pj = np.einsum("bkt,btc->bkc", Phi, beta).reshape(b, k, 3, 4)
        z = np.einsum("bkij,nj->bkni", Pj, self.X)
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.linalg.norm(z[..., :2] / z[..., 2:] - yj, axis=-1)  # (b, k, n)
        r = np.where(mj, r, 0.0)
        rms = np.sqrt((r**2).sum(axis=2) / np.maximum(mj.sum(axis=2), 1))
        return np.where(np.isfinite(rms), rms, np.inf)

    @staticmethod
    def _joint_solve(Phi: Array, Mj: Array, w: Array) -> tuple[Array, Array]:
        """The field's coefficients (b, T, 12) minimising the samples' algebraic error
        sum_j w_j vec(P(q_j))^T M_j vec(P(q_j)), P(q_j) = sum_t Phi_jt beta_t, with
        |beta_0| = 1 (the slopes eliminated: the smallest eigenvector of a Schur
        complement)."""
        b, k, T = Phi.shape
        G = np.einsum("bk,bkt,bku,bkxy->btxuy", w, Phi, Phi, Mj).reshape(b, 12 * T, 12 * T)
        G00, G0s, Gss = G[:, :12, :12], G[:, :12, 12:], G[:, 12:, 12:]
        tr = np.trace(Gss, axis1=1, axis2=2)[:, None, None] / max(12 * (T - 1), 1)
        Gss = Gss + 1e-9 * tr * np.eye(12 * (T - 1))
        X = np.linalg.solve(Gss, np.swapaxes(G0s, 1, 2))                # (b, 12(T-1), 12)
        S = G00 - G0s @ X
        S = 0.5 * (S + np.swapaxes(S, 1, 2))
        ev, U = np.linalg.eigh(S)
        gap = ev[:, 1] / np.maximum(ev[:, 0], 1e-300)
        b0 = U[:, :, 0]                                                 # (b, 12)
        bs = -np.einsum("bsc,bc->bs", X, b0).reshape(b, T - 1, 12)
        return np.concatenate([b0[:, None], bs], axis=1), gap

    @staticmethod
    def _solve(Phi: Array, Pj: Array, w: Array) -> Array:
        """Weighted least squares (b, T, 12) of Pj (b, k, 12) on Phi (b, k, T)."""
        G = np.einsum("bkt,bk,bku->btu", Phi, w, Phi)
        T = Phi.shape[2]
        ridge = _RIDGE * w.sum(axis=1)[:, None, None] * np.eye(T)
        ridge[:, 0, 0] = 0.0
        rhs = np.einsum("bkt,bk,bkc->btc", Phi, w, Pj)
        return np.linalg.solve(G + ridge, rhs)

    def _miss(self, P: Array, P_ref: Array) -> Array:
        """RMS distance (C,) between the images of X by cameras P and P_ref (C, 3, 4)."""
        z1 = np.einsum("cij,nj->cni", P, self.X)
        z2 = np.einsum("cij,nj->cni", P_ref, self.X)
        with np.errstate(divide="ignore", invalid="ignore"):
            e = z1[..., :2] / z1[..., 2:] - z2[..., :2] / z2[..., 2:]
        r = np.sqrt(np.mean(np.sum(e**2, axis=2), axis=1))
        return np.where(np.isfinite(r), r, np.inf)


def fit_camera_field(X: Array, q: Array, y: Array, scale: float, radius: float,
                     settings: CameraFieldSettings | None = None) -> CameraField:
    """Resect every sample's camera and index them for :meth:`CameraField.cameras_at`.

    Parameters
    ----------
    X : ndarray, shape (n, 4)
        The known points' projective structure.
    q : ndarray, shape (P, N)
        The samples' joints.
    y : ndarray, shape (P, n, 2)
        The samples' readings of the known points, in X's image coordinates (NaN: not seen).
    scale : float
        Pixels per unit of those coordinates.
    radius : float
        Joints farther than this (rad) from every sample with a camera get none.
    settings : CameraFieldSettings, optional
    """
    st = settings if settings is not None else CameraFieldSettings()
    q = np.asarray(q, float)
    y = np.asarray(y, float)
    if q.ndim != 2 or y.ndim != 3 or len(q) != len(y):
        raise InputError(f"q must be (P, N) and y (P, n, 2) with the same P, got {q.shape} "
                         f"and {y.shape}")
    check_positive(scale, "scale")
    check_positive(radius, "radius")
    X = np.asarray(X, float)
    P, inl = robust_resect_batch(X, y, st.resect_px / scale)
    have = np.isfinite(P).all(axis=(1, 2))
    if st.joint:
        # Every sample with 3 or more points takes part; a resected one with its inliers.
        tracked = np.isfinite(y).all(axis=2)
        inl = np.where(have[:, None], inl, tracked)
        have = inl.sum(axis=1) >= 3
    yy = np.where(inl[..., None], y, 0.0)
    A = np.zeros(y.shape[:2] + (2, 12))
    A[:, :, 0, 0:4] = X
    A[:, :, 0, 8:12] = -yy[..., :1] * X
    A[:, :, 1, 4:8] = X
    A[:, :, 1, 8:12] = -yy[..., 1:2] * X
    A *= inl[..., None, None]
    M = np.einsum("pnra,pnrb->pab", A, A)
    qh = q[have] if have.any() else np.zeros((1, q.shape[1])) + np.inf
    return CameraField(X=X, q=q[have], cameras=P[have], inliers=inl[have], y=yy[have],
                       M=M[have], scale=float(scale), radius=float(radius), settings=st,
                       tree=cKDTree(qh))
