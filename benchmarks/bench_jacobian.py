"""Benchmark of the robust Jacobian estimator against its peers, and the experiments behind
docs/estimation_choices.md.

    python benchmarks/bench_jacobian.py [--quick] [--out bench_jacobian.json]
    python benchmarks/bench_jacobian.py --choices [--quick]   # the design-choice tables

Neighbourhoods are generated here, independent of uvsopt.sim: an eye-in-hand 4-DOF arm with the
Barrett WAM's published DH parameters, a 500 px pinhole camera on the last link and four target
points in a 10 cm square 0.5 m ahead of it at the nominal configuration (M = 8, N = 4). A
5,000-sample database is drawn uniformly within +-0.1 rad of the nominal configuration with
0.5 px tracker noise, queries are fresh readings in the same box, and their K = 100 nearest
neighbours in joint space form the neighbourhoods. The reference is the noiseless map's true
Jacobian (central differences).

Outliers follow docs/method.md §4, applied to a fraction of the neighbours, always to the same
point (the worst case for the point-wise fit): "lost" sets point 1 to (0, 0) (the source's
convention; NaN is the easy case, simply left out), "offset" moves point 1 by 100 px, "swap"
slides point 2 onto point 1.

Accuracy is the normalized error: nu = ||J_true - J||_F divided by the median nu of the same
estimator on the clean version of the same neighbourhoods.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from uvsopt.estimation.jacobian import jacobian_error, robust_jacobian
from uvsopt.estimation.outliers import local_estimate, local_estimate_batch
from uvsopt.runners.peers import PEERS as PEER_FACTORIES

# --- the synthetic visual-motor map ---------------------------------------------------------

DH_A = np.array([0.0, 0.0, 0.045, -0.045])
DH_ALPHA = np.array([-np.pi / 2, np.pi / 2, -np.pi / 2, np.pi / 2])
DH_D = np.array([0.0, 0.0, 0.55, 0.0])
TOOL = 0.3  # camera 0.3 m along the last link's z axis
FOCAL, CX, CY = 500.0, 320.0, 240.0
Q_NOMINAL = np.array([0.2, 0.6, -0.1, 1.4])


def camera_poses(Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera rotations (P, 3, 3) and positions (P, 3) of joint vectors Q (P, 4)."""
    Q = np.atleast_2d(Q)
    T = np.broadcast_to(np.eye(4), (Q.shape[0], 4, 4)).copy()
    for i in range(4):
        c, s = np.cos(Q[:, i]), np.sin(Q[:, i])
        ca, sa = np.cos(DH_ALPHA[i]), np.sin(DH_ALPHA[i])
        A = np.zeros((Q.shape[0], 4, 4))
        A[:, 0, 0], A[:, 0, 1], A[:, 0, 2], A[:, 0, 3] = c, -s * ca, s * sa, DH_A[i] * c
        A[:, 1, 0], A[:, 1, 1], A[:, 1, 2], A[:, 1, 3] = s, c * ca, -c * sa, DH_A[i] * s
        A[:, 2, 1], A[:, 2, 2], A[:, 2, 3] = sa, ca, DH_D[i]
        A[:, 3, 3] = 1.0
        T = T @ A
    R = T[:, :3, :3]
    t = T[:, :3, 3] + TOOL * R[:, :, 2]
    return R, t


def _target() -> np.ndarray:
    R, t = camera_poses(Q_NOMINAL)
    corners = np.array([[-0.05, -0.05, 0.5], [0.05, -0.05, 0.5], [0.05, 0.05, 0.5],
                        [-0.05, 0.05, 0.5]])
    return t[0] + corners @ R[0].T


TARGET = _target()  # (4, 3) world points; points 1 and 2 are 100 px apart at Q_NOMINAL


def features(Q: np.ndarray) -> np.ndarray:
    """Noiseless features (P, 8) = [u1, v1, ..., u4, v4] of joint vectors Q (P, 4)."""
    R, t = camera_poses(Q)
    pc = np.einsum("pji,pkj->pki", R, TARGET[None] - t[:, None, :])  # R^T (X - t)
    uv = np.stack([FOCAL * pc[..., 0] / pc[..., 2] + CX, FOCAL * pc[..., 1] / pc[..., 2] + CY],
                  axis=-1)
    return uv.reshape(Q.shape[0] if Q.ndim == 2 else 1, 8)


def true_jacobians(Q: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """True Jacobians (P, 8, 4) by central differences of the noiseless map."""
    Q = np.atleast_2d(Q)
    J = np.empty((Q.shape[0], 8, 4))
    for j in range(4):
        e = np.zeros(4)
        e[j] = h
        J[:, :, j] = (features(Q + e) - features(Q - e)) / (2 * h)
    return J


@dataclass(frozen=True)
class Neighbourhoods:
    """T queries with their K nearest database neighbours (clean) and true Jacobians."""

    q: np.ndarray  # (T, N)
    s: np.ndarray  # (T, M) noisy readings of the queries
    s_true: np.ndarray  # (T, M) noiseless
    q_nb: np.ndarray  # (T, K, N)
    s_nb: np.ndarray  # (T, K, M)
    J: np.ndarray  # (T, M, N)


def make_database(n: int, spread: float, noise: float, rng: np.random.Generator):
    Q = Q_NOMINAL + rng.uniform(-spread, spread, size=(n, 4))
    return Q, features(Q) + rng.normal(0.0, noise, size=(n, 8))


def make_neighbourhoods(
    trials: int, K: int = 100, *, n_db: int = 5000, spread: float = 0.1, noise: float = 0.5,
    seed: int = 0,
) -> Neighbourhoods:
    rng = np.random.default_rng(seed)
    Qdb, Sdb = make_database(n_db, spread, noise, rng)
    q = Q_NOMINAL + rng.uniform(-spread, spread, size=(trials, 4))
    s_true = features(q)
    s = s_true + rng.normal(0.0, noise, size=s_true.shape)
    _, idx = cKDTree(Qdb).query(q, k=K)
    return Neighbourhoods(q, s, s_true, Qdb[idx], Sdb[idx], true_jacobians(q))


KINDS = ("lost", "offset", "swap")


def corrupt(S: np.ndarray, frac: float, kind: str, rng: np.random.Generator) -> tuple:
    """Corrupt point 1 (swap: point 2) of ``round(frac K)`` random samples of each row of S.

    S is (T, K, M) or (T, M) (then K = 1 and ``frac`` is a probability). Returns the corrupted
    copy and the mask (T, K) of corrupted samples.
    """
    S = np.array(S, dtype=float)
    squeeze = S.ndim == 2
    if squeeze:
        S = S[:, None, :]
    T, K, _ = S.shape
    mask = np.zeros((T, K), dtype=bool)
    if squeeze:
        mask[:, 0] = rng.random(T) < frac
    else:
        n_out = int(round(frac * K))
        for t in range(T):
            mask[t, rng.choice(K, n_out, replace=False)] = True
    if kind == "lost":
        S[mask, 0:2] = 0.0
    elif kind == "offset":
        S[mask, 0] += 100.0
    elif kind == "swap":
        S[mask, 2:4] = S[mask, 0:2]
    else:
        raise ValueError(kind)
    return (S[:, 0] if squeeze else S), (mask[:, 0] if squeeze else mask)


# --- estimators under comparison -------------------------------------------------------------

def source_algorithm3(dq: np.ndarray, ds: np.ndarray, max_iter: int = 20, tol: float = 1e-6):
    """A literal transcription of the source's Algorithm 3 (JACOBIANESTIRLS), for one group.

    ``x_k = ||ds_k||``, sigma = MAD of x (kept fixed), initial binary weights ``x_k <= 2.5
    sigma``, then IRLS with the GM weight ``2 sigma^2 / (e^2 + sigma^2)^2`` and a pseudo-inverse
    of ``W dQ`` by SVD in every iteration (W = sqrt of the weights, the IRLS reading).
    """
    x = np.linalg.norm(ds, axis=1)
    sigma = 1.4826 * np.median(np.abs(x - np.median(x)))
    w = (x <= 2.5 * sigma).astype(float)
    JT = np.zeros((dq.shape[1], ds.shape[1]))
    for _ in range(max_iter):
        sw = np.sqrt(w)[:, None]
        U, sv, Vt = np.linalg.svd(sw * dq, full_matrices=False)
        keep = sv > sv[0] * 1e-12
        JT_new = Vt[keep].T @ ((U[:, keep].T @ (sw * ds)) / sv[keep, None])
        e = np.linalg.norm(dq @ JT_new - ds, axis=1)
        w = 2 * sigma**2 / (e**2 + sigma**2) ** 2
        converged = np.linalg.norm(JT_new - JT) < tol
        JT = JT_new
        if converged:
            break
    return JT.T


def source_pointwise(q, s, q_nb, s_nb):
    """Algorithm 3 point by point (4.22), on differences to the query, NaN rows left out."""
    dq, ds = q - q_nb, s - s_nb
    rows = []
    for i in range(0, ds.shape[1], 2):
        ok = ~np.isnan(ds[:, i : i + 2]).any(axis=1)
        rows.append(source_algorithm3(dq[ok], ds[ok, i : i + 2]))
    return np.vstack(rows)


def uvsopt_single(q, s, q_nb, s_nb, **kw):
    return local_estimate(q, s, q_nb, s_nb, **kw).J


def uvsopt_diff(q, s, q_nb, s_nb, **kw):
    return robust_jacobian(q - q_nb, s - s_nb, pointwise=True, **kw).J


PEERS: dict[str, Callable] = {
    "uvsopt GM point-wise (K+1)": uvsopt_single,
    "uvsopt LLS": lambda q, s, q_nb, s_nb: local_estimate(q, s, q_nb, s_nb, estimator="ls").J,
    "source Algorithm 3": source_pointwise,
    **{name: factory() for name, factory in PEER_FACTORIES.items()},
}


def _call(name: str, fn: Callable, nb: Neighbourhoods, S_nb: np.ndarray, t: int) -> np.ndarray:
    if name.startswith(("statsmodels", "sklearn")):
        return fn(nb.q[t], nb.q_nb[t], S_nb[t])
    return fn(nb.q[t], nb.s[t], nb.q_nb[t], S_nb[t])


def nu(J: np.ndarray, J_true: np.ndarray) -> np.ndarray:
    """Jacobian errors ||J_true - J||_F over the leading axis."""
    return np.sqrt(np.sum((J - J_true) ** 2, axis=(-2, -1)))


def evaluate(name: str, fn: Callable, nb: Neighbourhoods, cases: dict[str, np.ndarray],
             trials: int) -> dict[str, float]:
    """Median normalized error per case and the median time per query (s) on every case."""
    out: dict[str, float] = {}
    times: list[float] = []
    errs = {}
    for case, S_nb in cases.items():
        e = np.empty(trials)
        for t in range(trials):
            t0 = time.perf_counter()
            J = _call(name, fn, nb, S_nb, t)
            times.append(time.perf_counter() - t0)
            e[t] = nu(J, nb.J[t])
        errs[case] = e
    clean = np.nanmedian(errs["clean"])
    out["nu_clean"] = float(clean)
    for case, e in errs.items():
        if case != "clean":
            out[case] = float(np.nanmedian(e) / clean)
    out["time"] = float(np.median(times))
    return out


def outlier_cases(nb: Neighbourhoods, fracs: tuple[float, ...], seed: int) -> dict:
    rng = np.random.default_rng(seed)
    cases = {"clean": nb.s_nb}
    for frac in fracs:
        for kind in KINDS:
            cases[f"{kind} {int(round(frac * 100))} %"] = corrupt(nb.s_nb, frac, kind, rng)[0]
    return cases


def _result(name, value, unit, baseline, baseline_value, smaller_is_better=True) -> dict:
    ratio = baseline_value / value if smaller_is_better else value / baseline_value
    return dict(name=name, value=value, unit=unit, baseline=baseline,
                baseline_value=baseline_value, ratio=ratio)


def run_benchmark(quick: bool) -> list[dict]:
    trials = 20 if quick else 100
    slow_trials = 2 if quick else 20
    # Peers that cost 10-100 ms a query run fewer trials (scikit-learn's always; statsmodels'
    # too in the quick mode, which only checks that the comparison runs).
    slow = ("sklearn", "statsmodels") if quick else ("sklearn",)
    nb = make_neighbourhoods(max(trials, 1000), seed=1)
    cases = outlier_cases(nb, (0.3,), seed=2)
    results = []
    table = {}
    for name, fn in PEERS.items():
        n = slow_trials if name.startswith(slow) else trials
        table[name] = evaluate(name, fn, nb, cases, n)
    ours = table["uvsopt GM point-wise (K+1)"]

    # end to end: a 5,000-sample VisualMotorDatabase with 30 % of its samples corrupted
    # (offset, point 1), every third query corrupted too
    from uvsopt.memory import VisualMotorDatabase

    rng = np.random.default_rng(5)
    Qdb, Sdb = make_database(5000, 0.1, 0.5, rng)
    Sdb, _ = corrupt(Sdb[None], 0.3, "offset", rng)
    db = VisualMotorDatabase(n_joints=4, n_features=8)
    db.extend(Qdb, Sdb[0])
    B = 2000 if quick else 10000
    Qq = Q_NOMINAL + rng.uniform(-0.1, 0.1, size=(B, 4))
    Sq = features(Qq) + rng.normal(0.0, 0.5, size=(B, 8))
    Sq[::3, 0] += 100.0
    times = []
    for _rep in range(3):
        for t in range(min(B, 300)):
            t0 = time.perf_counter()
            db.estimate(Qq[t], Sq[t])
            times.append(time.perf_counter() - t0)
    single = float(np.median(times))
    src = table["source Algorithm 3"]["time"]
    results.append(_result(
        "single query: db.estimate (kNN in 5,000 samples + K+1 point-wise IRLS-GM + "
        "replacement, K=100, M=8, N=4, 30 % outliers), median", single * 1e3, "ms",
        "source's reported 10 ms", 10.0))
    results.append(_result("single query: local_estimate alone, median", ours["time"] * 1e3,
                           "ms", "source Algorithm 3 (SVD per iteration), same run",
                           src * 1e3))

    def best_rate(fn, n):
        best = np.inf
        for _rep in range(3):
            t0 = time.perf_counter()
            fn()
            best = min(best, time.perf_counter() - t0)
        return n / best

    t0 = time.perf_counter()
    for t in range(200):
        db.estimate(Qq[t], Sq[t])
    loop_rate = 200 / (time.perf_counter() - t0)
    results.append(_result("batch: db.estimate_batch (kNN + estimate)",
                           best_rate(lambda: db.estimate_batch(Qq, Sq), B), "queries/s",
                           "loop of db.estimate", loop_rate, smaller_is_better=False))
    idx, _ = db.neighbours_batch(Qq, 100)
    Q_nb, S_nb = db.q[idx], db.s[idx]
    results.append(_result("batch: local_estimate_batch (neighbours given)",
                           best_rate(lambda: local_estimate_batch(Qq, Sq, Q_nb, S_nb), B),
                           "queries/s", "loop of db.estimate", loop_rate,
                           smaller_is_better=False))

    for name, row in table.items():
        if name.startswith("uvsopt GM"):
            continue
        results.append(_result(f"time per query vs {name}", ours["time"] * 1e3, "ms", name,
                               row["time"] * 1e3))
        worst_ours = max(v for k, v in ours.items() if "%" in k)
        worst_peer = max(v for k, v in row.items() if "%" in k)
        results.append(_result(f"worst normalized error at 30 % vs {name}", worst_ours, "",
                               name, worst_peer))
    print_table(table)
    return results


def print_table(table: dict[str, dict[str, float]]) -> None:
    cols = [k for k in next(iter(table.values())) if "%" in k]
    print("| estimator | nu clean (px/rad) | " + " | ".join(cols) + " | time/query (ms) |")
    print("|---" * (len(cols) + 3) + "|")
    for name, row in table.items():
        cells = [f"{row['nu_clean']:.1f}"] + [f"{row[c]:.2f}" for c in cols]
        print(f"| {name} | " + " | ".join(cells) + f" | {row['time'] * 1e3:.3f} |")


# --- the design-choice experiments of docs/estimation_choices.md ----------------------------

def _batch_errors(nb: Neighbourhoods, S_nb: np.ndarray, **kw) -> np.ndarray:
    return nu(local_estimate_batch(nb.q, nb.s, nb.q_nb, S_nb, **kw).J, nb.J)


def choice_table(nb: Neighbourhoods, cases: dict, configs: list[tuple[str, dict]]) -> None:
    base = np.nanmedian(_batch_errors(nb, nb.s_nb, estimator="ls"))
    cols = [k for k in cases if k != "clean"]
    print("| configuration | clean: nu / nu_LLS | " + " | ".join(cols) + " |")
    print("|---" * (len(cols) + 2) + "|")
    for label, kw in configs:
        e = {k: _batch_errors(nb, S, **kw) for k, S in cases.items()}
        c = np.nanmedian(e["clean"])
        cells = [f"{c / base:.3f}"] + [f"{np.nanmedian(e[k]) / c:.2f}" for k in cols]
        print(f"| {label} | " + " | ".join(cells) + " |")
    print()


def diff_table(nb: Neighbourhoods, cases: dict) -> None:
    T = nb.q.shape[0]
    cols = [k for k in cases if k != "clean"]

    def errs(S_nb, **kw):
        return np.array([
            jacobian_error(nb.J[t], robust_jacobian(nb.q[t] - nb.q_nb[t], nb.s[t] - S_nb[t],
                                                    **kw).J)
            for t in range(T)
        ])

    print("| configuration | clean: nu / nu_LLS(K+1) | " + " | ".join(cols) + " |")
    print("|---" * (len(cols) + 2) + "|")
    base = np.nanmedian(_batch_errors(nb, nb.s_nb, estimator="ls"))
    for pointwise in (True, False):
        for label, kw in [("LLS", dict(estimator="ls")), ("default", {}),
                          ("source literal", dict(init="raw", sigma_update="fixed",
                                                  refine="none"))]:
            e = {k: errs(S, pointwise=pointwise, **kw) for k, S in cases.items()}
            c = np.nanmedian(e["clean"])
            cells = [f"{c / base:.3f}"] + [f"{np.nanmedian(e[k]) / c:.2f}" for k in cols]
            print(f"| {label}, pointwise={pointwise} | " + " | ".join(cells) + " |")
    print()


def detection_table(nb: Neighbourhoods, fracs: tuple[float, ...], seed: int) -> None:
    """Outlier labelling and replacement at the query (E5): every query has point 1 (swap:
    point 2) corrupted, and the same fraction of its neighbours."""
    rng = np.random.default_rng(seed)
    print("| type | outliers | detection (query) | false positives (query) | "
          "detection (neighbours) | false pos. (neighbours) | replacement error median, "
          "transfer (px) | median (px) | nu / nu_clean |")
    print("|---" * 9 + "|")
    T = nb.q.shape[0]
    clean = np.nanmedian(_batch_errors(nb, nb.s_nb))
    for kind in KINDS:
        for frac in fracs:
            S_nb, mask = corrupt(nb.s_nb, frac, kind, rng)
            S_q, _ = corrupt(nb.s, 1.0, kind, rng)
            pt = 1 if kind == "swap" else 0
            res = {}
            for repl in ("transfer", "median"):
                from uvsopt.estimation.outliers import _local

                loc = _local(nb.q, S_q, nb.q_nb, S_nb, estimator="gm", replacement=repl,
                             pointwise=True, fit_kwargs={})
                res[repl] = loc
            loc = res["transfer"]
            det = loc.outlier_points[:, pt].mean()
            others = [j for j in range(4) if j != pt]
            fp = loc.outlier_points[:, others].mean()
            nb_out = ~loc.inliers[:, pt, :-1]
            det_nb = nb_out[mask].mean()
            fp_nb = np.concatenate([nb_out[~mask], (~loc.inliers[:, others, :-1]).ravel()]).mean()
            errs = {}
            for repl, lr in res.items():
                errs[repl] = np.median(np.linalg.norm(
                    lr.s.reshape(T, 4, 2)[:, pt] - nb.s_true.reshape(T, 4, 2)[:, pt], axis=-1))
            nrm = np.nanmedian(nu(loc.J, nb.J)) / clean
            print(f"| {kind} | {int(frac * 100)} % | {det:.1%} | {fp:.1%} | {det_nb:.1%} | "
                  f"{fp_nb:.1%} | {errs['transfer']:.2f} | {errs['median']:.2f} | {nrm:.2f} |")
    print()


def run_choices(quick: bool) -> None:
    import uvsopt.estimation.jacobian as jac

    T = 100 if quick else 400
    for spread in (0.1, 0.3):
        nb = make_neighbourhoods(T, seed=11, spread=spread)
        cases = outlier_cases(nb, (0.3, 0.45), seed=12)
        print(f"### Database within +-{spread} rad, {T} neighbourhoods, K = 100\n")
        print("Open points of docs/method.md §3 (GM, point-wise K+1 fit; normalized errors):\n")
        configs = []
        for init in ("raw", "median", "lts"):
            for su in ("fixed", "mad"):
                for refine in ("none", "ls"):
                    configs.append((f"init={init}, sigma_update={su}, refine={refine}",
                                    dict(init=init, sigma_update=su, refine=refine)))
        choice_table(nb, cases, configs)
        print("Inlier cut-off of the final step (quantile of sigma chi_d), defaults otherwise:\n")
        # An experiment on a private constant, set back afterwards.
        saved = jac._INLIER_QUANTILE
        for qnt in (0.99, 0.999, 0.9999, 0.99999):
            jac._INLIER_QUANTILE = qnt
            choice_table(nb, cases, [(f"quantile {qnt}", {})])
        jac._INLIER_QUANTILE = saved
        print("Estimators, default settings otherwise:\n")
        choice_table(nb, cases, [(name, dict(estimator=name))
                                 for name in ("ls", "l1", "huber", "cauchy", "bw", "gm")])
        print("robust_jacobian on differences to the query (the source's formulation):\n")
        diff_table(nb, cases)
        print("Detection and replacement (query and neighbours corrupted):\n")
        detection_table(nb, (0.1, 0.2, 0.3, 0.4), seed=13)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer trials")
    ap.add_argument("--out", default="bench_jacobian.json", help="JSON results path")
    ap.add_argument("--choices", action="store_true",
                    help="print the design-choice tables instead of benchmarking")
    args = ap.parse_args(argv)
    if args.choices:
        run_choices(args.quick)
        return 0
    results = run_benchmark(args.quick)
    print()
    print("| measure | uvsopt | baseline | baseline value | ratio (> 1: uvsopt better) |")
    print("|---|---|---|---|---|")
    for r in results:
        print(f"| {r['name']} | {r['value']:.4g} {r['unit']} | {r['baseline']} | "
              f"{r['baseline_value']:.4g} | {r['ratio']:.2f} |")
    with open(args.out, "w") as f:
        json.dump({"results": results}, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
