"""The camera at any joints, fitted to the memory's samples' own readings of the known points.

Every stored sample ``j`` of the memory holds readings ``y_j`` (n, 2) of the known points (the
target's, the known obstacles' vertices), whose projective structure ``X`` (n, 4) is fixed
once. The camera ``K [R(q) | t(q)]``, in any fixed projective frame, has entries that are
smooth functions of the joints. Around a centre ``q_c`` it is fitted as a polynomial of the
joints (quadratic, or linear where the samples fix no quadratic),

    P(q) = sum_t phi_t(q - q_c) beta_t,   phi = (1, dq, dq_a dq_b),

to the readings of the ``k`` samples nearest ``q_c`` at once: each reading of a point gives
the two DLT equations ``y_u P^3 X - P^1 X = 0``, ``y_v P^3 X - P^2 X = 0``, linear in the
coefficients, so the fit is one homogeneous least-squares problem (tricube weights in the
joint distance, ``|beta_0| = 1``; the slopes are eliminated and ``beta_0`` is the smallest
eigenvector of a 12 x 12 Schur complement). A sample with fewer than 6 points in view still
constrains the field (a camera per sample would need 6). Only the camera's entries are a
polynomial; the perspective division is not linearised.

The memory's readings hold outliers (a point offset, lost, or slid onto another): a sample
with 7 or more points is resected on its own first and the points its camera misses by more
than ``resect_px`` are left out (one at a time, the one whose removal explains the rest best);
after a first fit the samples the field misses by more than ``reject_px`` (RMS, or 3 times the
median, if larger) are left out and the field refitted. A field the samples do not fix (too
few of them see points off the target's plane: the Schur complement's two smallest
eigenvalues within ``min_gap``) or that misses the samples it kept is not returned.
Everything comes from readings: the samples' joints and images.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from uvsopt._validation import check_positive
from uvsopt.errors import InputError

__all__ = ["CameraField", "CameraFieldSettings", "LocalCamera", "fit_camera_field",
           "robust_resect_batch"]

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.intp]

#: Ridge (relative to the mean diagonal) on the slopes' normal equations.
_RIDGE = 1e-9


@dataclass(frozen=True)
class CameraFieldSettings:
    """How the camera at any joints is fitted to the memory's samples.

    Attributes
    ----------
    k : int
        Nearest samples of one local fit (about 0.25 rad around the centre for the WAM's and
        the UR5's memories).
    degree : int
        2: quadratic in ``q - q_c`` (linear where the samples fix no quadratic); 1: linear.
    resect_px : float
        A sample's point whose reprojection residual under the sample's own camera exceeds
        this (px) is an outlier.
    reject_px : float
        A sample the field misses by more than this (px, RMS reprojection of its points; or 3
        times the median miss, if larger) is left out of the refit; a refitted field missing
        its samples by more (weighted mean) is none.
    min_gap : float
        Smallest ratio of the Schur complement's second smallest eigenvalue to its smallest
        (below: the samples do not fix the camera).
    """

    k: int = 1000
    degree: int = 2
    resect_px: float = 3.0
    reject_px: float = 3.0
    min_gap: float = 50.0

    def __post_init__(self) -> None:
        check_positive(self.k, "k", integer=True)
        if self.degree not in (1, 2):
            raise InputError(f"degree must be 1 or 2, got {self.degree!r}")
        check_positive(self.resect_px, "resect_px")
        check_positive(self.reject_px, "reject_px")
        check_positive(self.min_gap, "min_gap")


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


@dataclass(frozen=True)
class LocalCamera:
    """The camera as a polynomial of the joints around ``q_c`` (module notes)."""

    q_c: Array
    beta: Array
    degree: int
    radius: float

    def cameras(self, Q: Array) -> Array:
        """Cameras (B, 3, 4) at joints Q (B, N) (unit norm at ``q_c``, not normalised
        elsewhere: the scale of a camera changes no image)."""
        Q = np.atleast_2d(np.asarray(Q, float))
        return (_design(Q - self.q_c, self.degree) @ self.beta).reshape(len(Q), 3, 4)


@dataclass
class CameraField:
    """The memory's samples' readings of the known points, ready for local camera fits.

    Built by :func:`fit_camera_field`. Image coordinates are those of ``X`` (the caller's
    normalised ones: ``y = (s - centre) / scale``); ``scale`` turns them into pixels for the
    thresholds.
    """

    X: Array
    q: Array
    inliers: BoolArray
    y: Array
    M: Array
    scale: float
    settings: CameraFieldSettings
    tree: cKDTree

    def extend(self, q: Array, y: Array) -> None:
        """Add samples: joints q (B, N), readings y (B, n, 2) of the known points (X's image
        coordinates, NaN: not seen)."""
        q = np.atleast_2d(np.asarray(q, float))
        have, inl, yy, M = _samples(self.X, np.asarray(y, float).reshape(len(q), -1, 2),
                                    self.scale, self.settings)
        if not have.any():
            return
        self.q = np.vstack([self.q, q[have]])
        self.inliers = np.concatenate([self.inliers, inl[have]])
        self.y = np.concatenate([self.y, yy[have]])
        self.M = np.concatenate([self.M, M[have]])
        self.tree = cKDTree(self.q)

    @property
    def n_samples(self) -> int:
        """Samples with 3 or more points."""
        return len(self.q)

    def local(self, q_c: Array) -> LocalCamera | None:
        """The camera fitted around joints ``q_c`` (N,); None where the samples do not fix
        one."""
        q_c = np.asarray(q_c, float)
        N = q_c.size
        k = min(self.settings.k, self.n_samples)
        if k < _design(np.zeros(N), 1).size + 2:
            return None
        d, idx = self.tree.query(q_c[None], k=k)
        d, idx = d.reshape(1, k), idx.reshape(1, k)
        for degree in range(self.settings.degree, 0, -1):
            if k < _design(np.zeros(N), degree).size + 2:
                continue
            beta, good = self._fit(q_c[None], d, idx, degree)
            if good[0]:
                return LocalCamera(q_c=q_c.copy(), beta=beta[0], degree=degree,
                                   radius=float(d[0, -1]))
        return None

    def _fit(self, Qi: Array, d: Array, idx: IntArray, degree: int
             ) -> tuple[Array, BoolArray]:
        """The fields' coefficients (b, T, 12) around Qi (b, N) from the samples idx (b, k)
        at distances d (b, k), and whether the samples fix each."""
        st = self.settings
        T = _design(np.zeros(Qi.shape[1]), degree).size
        h = d[:, -1:] * (1.0 + 1e-6) + 1e-12
        w = (1.0 - (d / h) ** 3) ** 3
        Phi = _design(self.q[idx] - Qi[:, None, :], degree)             # (b, k, T)
        Mj = self.M[idx]                                                # (b, k, 12, 12)
        beta, gap = _solve_field(Phi, Mj, w)                            # (b, T, 12)
        yj, mj = self.y[idx], self.inliers[idx]
        rms = self._sample_rms(Phi, beta, yj, mj)
        # The samples the field misses by far (a wrong point in a reading): out, refit.
        thr = np.maximum(st.reject_px / self.scale, 3.0 * np.median(rms, axis=1))
        w2 = np.where(rms <= thr[:, None], w, 0.0)
        redo = (w2 > 0).sum(axis=1) >= T + 2
        if redo.any():
            beta[redo], gap[redo] = _solve_field(Phi[redo], Mj[redo], w2[redo])
            rms[redo] = self._sample_rms(Phi[redo], beta[redo], yj[redo], mj[redo])
        with np.errstate(invalid="ignore", divide="ignore"):
            fit = (w2 * np.where(np.isfinite(rms), rms, 0.0)).sum(axis=1) / w2.sum(axis=1)
        good = redo & (gap >= st.min_gap) & (fit * self.scale <= st.reject_px)
        return beta, good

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


def _solve_field(Phi: Array, Mj: Array, w: Array) -> tuple[Array, Array]:
    """The coefficients (b, T, 12) minimising the samples' algebraic error
    sum_j w_j vec(P(q_j))^T M_j vec(P(q_j)), P(q_j) = sum_t Phi_jt beta_t, with
    |beta_0| = 1 (the slopes eliminated: the smallest eigenvector of a Schur complement),
    and the ratio (b,) of that complement's two smallest eigenvalues."""
    b, k, T = Phi.shape
    # G = sum_j w_j (Phi_j Phi_j^T) (x) M_j, as one matrix product per fit.
    outer = (w[:, :, None, None] * Phi[:, :, :, None] * Phi[:, :, None, :]).reshape(b, k, -1)
    G = (np.swapaxes(outer, 1, 2) @ Mj.reshape(b, k, 144)).reshape(b, T, T, 12, 12)
    G = G.transpose(0, 1, 3, 2, 4).reshape(b, 12 * T, 12 * T)
    G00, G0s, Gss = G[:, :12, :12], G[:, :12, 12:], G[:, 12:, 12:]
    tr = np.trace(Gss, axis1=1, axis2=2)[:, None, None] / max(12 * (T - 1), 1)
    Gss = Gss + _RIDGE * tr * np.eye(12 * (T - 1))
    X = np.linalg.solve(Gss, np.swapaxes(G0s, 1, 2))                    # (b, 12(T-1), 12)
    S = G00 - G0s @ X
    S = 0.5 * (S + np.swapaxes(S, 1, 2))
    ev, U = np.linalg.eigh(S)
    gap = ev[:, 1] / np.maximum(ev[:, 0], 1e-300)
    b0 = U[:, :, 0]                                                     # (b, 12)
    bs = -np.einsum("bsc,bc->bs", X, b0).reshape(b, T - 1, 12)
    return np.concatenate([b0[:, None], bs], axis=1), gap


def fit_camera_field(X: Array, q: Array, y: Array, scale: float,
                     settings: CameraFieldSettings | None = None) -> CameraField:
    """The samples' readings, their outliers labelled, ready for :meth:`CameraField.local`.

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
    settings : CameraFieldSettings, optional
    """
    st = settings if settings is not None else CameraFieldSettings()
    q = np.asarray(q, float)
    y = np.asarray(y, float)
    if q.ndim != 2 or y.ndim != 3 or len(q) != len(y):
        raise InputError(f"q must be (P, N) and y (P, n, 2) with the same P, got {q.shape} "
                         f"and {y.shape}")
    check_positive(scale, "scale")
    X = np.asarray(X, float)
    have, inl, yy, M = _samples(X, y, scale, st)
    return CameraField(X=X, q=q[have], inliers=inl[have], y=yy[have], M=M[have],
                       scale=float(scale), settings=st,
                       tree=cKDTree(q[have] if have.any() else q[:0]))


def _samples(X: Array, y: Array, scale: float, st: CameraFieldSettings
             ) -> tuple[BoolArray, BoolArray, Array, Array]:
    """Which samples take part (P,) (3 or more points), the points used (P, n), the readings
    (P, n, 2) and the algebraic-error blocks (P, 12, 12)."""
    P, inl = robust_resect_batch(X, y, st.resect_px / scale)
    resected = np.isfinite(P).all(axis=(1, 2))
    # A sample with a camera of its own keeps its inliers; the others all their points.
    inl = np.where(resected[:, None], inl, np.isfinite(y).all(axis=2))
    have = inl.sum(axis=1) >= 3
    yy = np.where(inl[..., None], y, 0.0)
    A = np.zeros(y.shape[:2] + (2, 12))
    A[:, :, 0, 0:4] = X
    A[:, :, 0, 8:12] = -yy[..., :1] * X
    A[:, :, 1, 4:8] = X
    A[:, :, 1, 8:12] = -yy[..., 1:2] * X
    A *= inl[..., None, None]
    M = np.einsum("pnra,pnrb->pab", A, A)
    return have, inl, yy, M
