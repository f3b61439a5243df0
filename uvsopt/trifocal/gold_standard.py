"""The Gold Standard trifocal estimate: maximum-likelihood refinement of a candidate (HZ Alg.
16.3), Levenberg-Marquardt over the second and third cameras and the 3-D points."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from uvsopt.trifocal.geometry import (
    CANONICAL_CAMERA,
    cameras_unchecked,
    tensor_canonical,
    triangulate,
)
from uvsopt.trifocal.linear_fit import CandidateFit

__all__ = [
    "gold_standard",
]

Array = NDArray[np.float64]



def gold_standard(fit: CandidateFit, ys: Array, scales: Array) -> CandidateFit:
    """Minimise the reprojection error in pixels over P2, P3 and the points, P1 = [I | 0].

    Levenberg-Marquardt on the sparse problem: each point X = (a, b, 1, rho) has 3 unknowns
    and touches the 24 camera entries only, so the normal equations are reduced to the
    cameras by the Schur complement (HZ A6.3). The cameras are over-parametrised (scale and the
    4-dof projective freedom that keeps P1 fixed); the damping takes care of that gauge.
    """
    P2, P3 = cameras_unchecked(fit.T, fit.e2, fit.e3)
    P2, P3 = P2 / np.linalg.norm(P2), P3 / np.linalg.norm(P3)
    P = np.stack([CANONICAL_CAMERA / np.sqrt(3.0), P2, P3])
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        X = triangulate(P, ys)
    pts = X[:, [0, 1, 3]]
    w = 1.0 / scales
    y1, y2, y3 = ys
    n = len(pts)

    def residuals(P2: Array, P3: Array, pts: Array) -> tuple[Array, list[Array], Array]:
        X = np.column_stack([pts[:, 0], pts[:, 1], np.ones(n), pts[:, 2]])
        r = [(pts[:, :2] - y1[:, :2]) * w[0]]
        zs = []
        for Pj, yj, wj in ((P2, y2, w[1]), (P3, y3, w[2])):
            z = X @ Pj.T
            zs.append(z)
            r.append((z[:, :2] / z[:, 2:] - yj[:, :2]) * wj)
        return np.stack(r, axis=1), zs, X

    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        r, zs, X = residuals(P2, P3, pts)
        cost = float(np.sum(r**2))
    if not np.isfinite(cost):
        return fit
    J1 = np.zeros((n, 2, 3))
    J1[:, 0, 0] = J1[:, 1, 1] = w[0]
    mu = None
    for _ in range(_LM_ITERATIONS):
        Jc, Jp = [], [J1]
        for Pj, z, wj in ((P2, zs[0], w[1]), (P3, zs[1], w[2])):
            D = np.zeros((n, 2, 3))
            D[:, 0, 0] = D[:, 1, 1] = wj / z[:, 2]
            D[:, :, 2] = -wj * z[:, :2] / z[:, 2:] ** 2
            Jc.append((D[:, :, :, None] * X[:, None, None, :]).reshape(n, 2, 12))
            Jp.append(D @ Pj[:, [0, 1, 3]])
        U = np.zeros((24, 24))
        U[:12, :12] = np.einsum("nki,nkj->ij", Jc[0], Jc[0])
        U[12:, 12:] = np.einsum("nki,nkj->ij", Jc[1], Jc[1])
        V = sum(np.swapaxes(J, -1, -2) @ J for J in Jp)
        W = np.concatenate([np.swapaxes(Jc[k], -1, -2) @ Jp[k + 1] for k in range(2)], axis=1)
        g_c = np.concatenate([np.einsum("nki,nk->i", Jc[k], r[:, k + 1]) for k in range(2)])
        g_p = sum(np.einsum("nka,nk->na", Jp[k], r[:, k]) for k in range(3))
        if mu is None:
            mu = 1e-3 * max(np.diag(U).max(), np.einsum("nii->", V) / (3 * n))
        accepted = False
        for _ in range(10):
            try:
                Vi = np.linalg.inv(V + mu * np.eye(3))
                Y = W @ Vi
                S = U + mu * np.eye(24) - np.einsum("nia,nja->ij", Y, W)
                dc = np.linalg.solve(S, -g_c + np.einsum("nia,na->i", Y, g_p))
            except np.linalg.LinAlgError:
                mu *= 4.0
                continue
            dp = np.einsum("nab,nb->na", Vi, -g_p - np.einsum("nia,i->na", W, dc))
            P2n, P3n = P2 + dc[:12].reshape(3, 4), P3 + dc[12:].reshape(3, 4)
            P2n, P3n = P2n / np.linalg.norm(P2n), P3n / np.linalg.norm(P3n)
            with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
                rn, zsn, Xn = residuals(P2n, P3n, pts + dp)
                new_cost = float(np.sum(rn**2))
            if np.isfinite(new_cost) and new_cost < cost:
                accepted = True
                break
            mu *= 4.0
        if not accepted:
            break
        converged = cost - new_cost <= 1e-10 * cost
        P2, P3, pts, r, zs, X, cost = P2n, P3n, pts + dp, rn, zsn, Xn, new_cost
        mu /= 3.0
        if converged:
            break
    e2, e3 = P2[:, 3], P3[:, 3]
    return CandidateFit(tensor_canonical(P2, P3), e2 / np.linalg.norm(e2), e3 / np.linalg.norm(e3))



_LM_ITERATIONS = 50
