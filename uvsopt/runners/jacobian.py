"""Experiments E1-E6 of docs/method.md section 7: robust Jacobian accuracy, speed, outlier handling.

One runner, ``kind = "jacobian"``, with ``experiment.mode`` one of:

- ``vs_k`` (E1, Fig. 7.2): error vs K with ``fraction`` outliers of each type;
- ``vs_outliers`` (E2, Fig. 7.3): error vs outlier fraction at one K;
- ``estimators`` (E3, Fig. 7.4): every M-estimator (and the peers, with ``peers = true``);
- ``timing`` (E4, Fig. 7.5): time per estimate vs K, iterations, batch throughput;
- ``replacement`` (E5/E6, Figs. 7.6-7.10): outlier detection, replacement error, Jacobian
  error with the query corrupted too.

Every trial draws a query configuration inside the explored region of a database built by
exploration of the simulated arm (tracker noise, no outliers), takes its K nearest neighbours,
corrupts a fraction of them (docs/method.md section 4), and compares the estimate with the
orthogonal-motion reference J_R (2.14)-(2.15), as the source does, and with the simulator's
true Jacobian. The normalized error is nu / median nu of the same estimator, same K, on the
clean version of the same neighbourhoods.

The robust fit uses ``experiment.model`` (default ``"auto"``: the second-order neighbourhood
model, docs/estimation_choices.md; ``"linear"`` the first-order one); LLS is always first order.

``success`` is judged against the experiment's stated bars (:func:`judge_bars`), for the
reported estimator (the first of ``experiment.estimators``), from the source's claims: a
median normalized error (vs J_R) of at most ``bar_normalized_error`` for every outlier type and
fraction up to ``bar_fraction`` (and every K from ``bar_k_min`` on); for the replacement modes
also a mean detection rate of at least ``bar_detection_rate`` and a median replacement error of
at most ``bar_replacement_error_px``; for the timing mode a median online estimate within
``bar_time_ms`` (the source's 10 ms at K = 100). ``bar_failures`` lists every condition that
missed its bar.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from uvsopt.errors import ScenarioError
from uvsopt.estimation.jacobian import MODELS
from uvsopt.estimation.mestimators import ESTIMATORS
from uvsopt.estimation.outliers import (
    LocalEstimate,
    PointNeighbourhoodEstimate,
    local_estimate,
    local_estimate_batch,
    local_estimate_per_point,
)
from uvsopt.runners._settings import merge_experiment
from uvsopt.sim.explore import explore
from uvsopt.sim.setup import build_world
from uvsopt.sim.tracker import OUTLIER_TYPES, corrupt_point
from uvsopt.viz import plots

MODES = ("vs_k", "vs_outliers", "estimators", "timing", "replacement")

DEFAULTS: dict[str, Any] = {
    "mode": "vs_k",
    "trials": 100,
    "samples": 5000,
    "radius": 0.1,
    "k": 100,
    "ks": [10, 20, 40, 60, 80, 100, 150, 200],
    "fraction": 0.3,
    "fractions": [0.0, 0.1, 0.2, 0.3, 0.4, 0.45, 0.5],
    "types": ["lost", "offset", "swap"],
    "estimators": ["gm", "ls"],
    "replacements": ["transfer", "median"],
    "delta": 0.02,
    "peers": False,
    "peers_list": ["statsmodels RLM TukeyBiweight", "statsmodels RLM Huber",
                   "sklearn RANSACRegressor"],
    "peer_trials": 20,
    "batch_queries": 5000,
    "query_inside": 0.8,
    "lost_value": "zero",
    # The neighbourhood model of the robust fit (uvsopt.estimation.jacobian.MODELS): the
    # second-order model with the order chosen per point by cross-validation.
    "model": "auto",
    # The replacement modes' neighbourhoods: "per_point" (a point tracked in fewer than
    # ``min_seen`` of the K nearest samples is fitted on the K nearest that track it,
    # uvsopt.estimation.outliers.local_estimate_per_point) or "shared" (the K nearest for all).
    "neighbourhood": "per_point",
    "min_seen": 30,
    # Candidate samples per query for the per-point neighbourhoods, as a multiple of K.
    "pool_factor": 10,
    # The bars of ``success`` (see judge_bars), for the reported (first) estimator.
    "bar_normalized_error": 1.5,
    "bar_fraction": 0.4,
    "bar_k_min": 40,
    "bar_detection_rate": 0.9,
    "bar_replacement_error_px": 5.0,
    "bar_time_ms": 10.0,
}


#: E5's detection is also reported over the queries whose corrupted points are tracked in at
#: least this many of their K + 1 rows (six per unknown of a first-order point fit, N = 4; with
#: per-point neighbourhoods, of each point's own rows).
WELL_SEEN_ROWS = 30

#: experiment.neighbourhood choices.
NEIGHBOURHOODS = ("per_point", "shared")


def experiment_settings(cfg: dict[str, Any]) -> dict[str, Any]:
    """The experiment table merged onto :data:`DEFAULTS`, unknown keys and wrong types refused."""
    exp = merge_experiment(cfg["experiment"], DEFAULTS)
    if exp["mode"] not in MODES:
        raise ScenarioError(f"experiment.mode must be one of {list(MODES)}, got {exp['mode']!r}")
    for t in exp["types"]:
        if t not in OUTLIER_TYPES:
            raise ScenarioError(f"experiment.types entries must be in {list(OUTLIER_TYPES)}: {t!r}")
    for e in exp["estimators"]:
        if e not in ESTIMATORS:
            raise ScenarioError(
                f"experiment.estimators entries must be in {sorted(ESTIMATORS)}: {e!r}"
            )
    if exp["model"] not in MODELS:
        raise ScenarioError(f"experiment.model must be one of {list(MODELS)}, got "
                            f"{exp['model']!r}")
    if exp["neighbourhood"] not in NEIGHBOURHOODS:
        raise ScenarioError(f"experiment.neighbourhood must be one of {list(NEIGHBOURHOODS)}, "
                            f"got {exp['neighbourhood']!r}")
    for key in ("min_seen", "pool_factor"):
        if isinstance(exp[key], bool) or not isinstance(exp[key], int) or exp[key] < 1:
            raise ScenarioError(f"experiment.{key} must be an integer >= 1, got {exp[key]!r}")
    if exp["trials"] < 1:
        raise ScenarioError(f"experiment.trials must be >= 1, got {exp['trials']}")
    return exp


@dataclass
class Trial:
    """One query and its neighbourhood, with both reference Jacobians."""

    q: np.ndarray          # (N,)
    s: np.ndarray          # (M,) clean reading at q (tracker noise)
    s_true: np.ndarray     # (M,)
    q_nb: np.ndarray       # (P, N) nearest first: K_max rows, or the per-point pool
    s_nb: np.ndarray       # (P, M)
    J_true: np.ndarray     # (M, N)
    J_orth: np.ndarray     # (M, N) orthogonal exploratory motions, noisy readings


def draw_trials(world: Any, db: Any, q0: np.ndarray, exp: dict[str, Any], k_max: int,
                seed: int, progress: bool, pool: int | None = None) -> list[Trial]:
    """Query configurations inside the explored box, their neighbourhoods and references.

    ``pool``: samples kept per query (nearest first), at least ``k_max``; default ``k_max``.
    """
    n_rows = k_max if pool is None else max(pool, k_max)
    trials = []
    r = exp["radius"] * exp["query_inside"]
    lo = np.maximum(q0 - r, world.robot.lower + 0.05)
    hi = np.minimum(q0 + r, world.robot.upper - 0.05)
    it = range(exp["trials"])
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="trials", unit="trial", leave=False)
    for i in it:
        rng = np.random.default_rng([seed, i])
        q = rng.uniform(lo, hi)
        reading = world.read(q, rng, outliers=False)
        idx, _ = db.neighbours(q, n_rows)
        cols = []
        for j in range(world.n_joints):
            dqj = np.zeros(world.n_joints)
            dqj[j] = exp["delta"]
            cols.append((world.read(q + dqj, rng, outliers=False).s - reading.s) / exp["delta"])
        trials.append(Trial(q, reading.s, reading.s_true, db.q[idx].copy(), db.s[idx].copy(),
                            world.true_jacobian(q), np.array(cols).T))
    return trials


def _corrupt(tr: Trial, k: int, kind: str, fraction: float, rng: np.random.Generator,
             query: bool, lv: str, pool_rng: np.random.Generator | None = None
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Neighbours (k, M) and query (M,) with outliers; masks of the corrupted points.

    ``lv`` is how a lost point reads: the source's zeros (a tracker reporting (0, 0) looks
    like a reading) or this project's NaN (which the estimator leaves out).

    An outlier corrupts a *reading*: only points the tracker reports (finite) are corrupted,
    and the fraction is of the neighbours that have one to corrupt (for "swap": both points
    of the wrong association tracked). On the wide (±0.3 rad) databases a third of the points
    are out of view; corrupting those would turn an absent reading into a "lost" one at
    (0, 0) and push the outlier share of a point that few neighbours see far above
    ``fraction``.

    With ``pool_rng`` the rows of the pool beyond the first ``k`` are corrupted too, at the
    same fraction and from that generator (so the first ``k`` rows and the query are those
    without it): ``S`` and ``mask`` then have the pool's rows.
    """
    S = tr.s_nb[:k].copy()
    m = tr.s.size // 2
    mask = np.zeros((k, m), bool)
    if fraction > 0:
        S, mask = _inject_tracked(S, kind, fraction, rng, lv)
    s = tr.s.copy()
    qmask = np.zeros(m, bool)
    if query:
        s1, m1 = _inject_tracked(s[None], kind, 1.0, rng, lv)
        s, qmask = s1[0], m1[0]
    if pool_rng is not None and tr.s_nb.shape[0] > k:
        rest, rest_mask = tr.s_nb[k:].copy(), np.zeros((tr.s_nb.shape[0] - k, m), bool)
        if fraction > 0:
            rest, rest_mask = _inject_tracked(rest, kind, fraction, pool_rng, lv)
        S, mask = np.vstack([S, rest]), np.vstack([mask, rest_mask])
    return S, s, mask, qmask


def _inject_tracked(S: np.ndarray, kind: str, fraction: float, rng: np.random.Generator,
                    lv: str) -> tuple[np.ndarray, np.ndarray]:
    """:func:`uvsopt.sim.tracker.inject_outliers` on tracked points only (:func:`_corrupt`)."""
    S = S.copy()
    P, M = S.shape
    m = M // 2
    tracked = np.isfinite(S.reshape(P, m, 2)).all(axis=-1)  # (P, m)
    mask = np.zeros((P, m), bool)
    if kind == "swap":
        eligible = tracked[:, 1] & tracked[:, 0]
    else:
        eligible = tracked.any(axis=1)
    rows = np.flatnonzero(eligible)
    n_bad = int(round(fraction * rows.size))
    if not n_bad:
        return S, mask
    for r in rng.choice(rows, size=n_bad, replace=False):
        if kind == "swap":
            p, other = 1, 0
        else:
            p, other = int(rng.choice(np.flatnonzero(tracked[r]))), None
        corrupt_point(S[r], p, kind, rng, lost_value=lv, other=other)
        mask[r, p] = True
    return S, mask


def _errors(J: np.ndarray, tr: Trial) -> tuple[float, float]:
    if not np.isfinite(J).all():
        return float("nan"), float("nan")
    return float(np.linalg.norm(J - tr.J_orth)), float(np.linalg.norm(J - tr.J_true))


def _summary(x: Sequence[float]) -> dict[str, float | None]:
    a = np.asarray(x, float)
    a = a[np.isfinite(a)]
    if not len(a):
        return {"median": None, "q25": None, "q75": None, "mean": None, "n": 0}
    return {"median": float(np.median(a)), "q25": float(np.percentile(a, 25)),
            "q75": float(np.percentile(a, 75)), "mean": float(np.mean(a)), "n": int(len(a))}


def _trial_accuracy(args: tuple) -> dict[tuple, tuple[float, float]]:
    """nu (orthogonal-motion and true reference) of one trial for every condition."""
    tr, i, ks, fractions, types, estimators, seed, lost_value, model = args
    out: dict[tuple, tuple[float, float]] = {}
    for k in ks:
        for est in estimators:
            e = local_estimate(tr.q, tr.s, tr.q_nb[:k], tr.s_nb[:k], estimator=est, model=model)
            out[(est, k, "clean", 0.0)] = _errors(e.J, tr)
        for kind in types:
            for f in fractions:
                if f == 0:
                    continue
                rng = np.random.default_rng([seed, i, k, OUTLIER_TYPES.index(kind),
                                             int(round(1000 * f))])
                S, s, _, _ = _corrupt(tr, k, kind, f, rng, False, lost_value)
                for est in estimators:
                    e = local_estimate(tr.q, s, tr.q_nb[:k], S, estimator=est, model=model)
                    out[(est, k, kind, f)] = _errors(e.J, tr)
    return out


def _accuracy_grid(trials: list[Trial], ks: Sequence[int], fractions: Sequence[float],
                   types: Sequence[str], estimators: Sequence[str], seed: int,
                   lost_value: str = "zero", sweep: dict[str, Any] | None = None,
                   model: str = "auto") -> dict[str, Any]:
    """nu (both references) for every (estimator, K, type, fraction), and clean baselines.

    Trials run through :func:`uvsopt.sweep.map_trials` (``sweep`` holds its ``workers`` /
    ``dask`` options); each trial draws only from its own seeds, so the numbers do not depend
    on where it ran.
    """
    from uvsopt.sweep import map_trials

    per_trial = map_trials(
        _trial_accuracy,
        [(tr, i, list(ks), list(fractions), list(types), list(estimators), seed, lost_value,
          model) for i, tr in enumerate(trials)],
        **(sweep or {}),
    )
    raw: dict[tuple, list[tuple[float, float]]] = {}
    for res in per_trial:
        for key, val in res.items():
            raw.setdefault(key, []).append(val)
    out: dict[str, Any] = {}
    for (est, k, kind, f), vals in raw.items():
        v = np.array(vals)
        clean = np.array(raw[(est, k, "clean", 0.0)])
        norm_orth = v[:, 0] / np.nanmedian(clean[:, 0])
        norm_true = v[:, 1] / np.nanmedian(clean[:, 1])
        rel_true = v[:, 1] / np.array([np.linalg.norm(t.J_true) for t in trials])
        out[f"{est}|{k}|{kind}|{f:g}"] = {
            "estimator": est, "k": k, "type": kind, "fraction": f,
            "normalized_error_orth": _summary(norm_orth),
            "normalized_error_true": _summary(norm_true),
            "relative_error_true": _summary(rel_true),
            "nu_orth": _summary(v[:, 0]),
        }
    return out


def _timing(trials: list[Trial], db: Any, ks: Sequence[int], estimators: Sequence[str],
            seed: int, batch_queries: int, model: str = "auto") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k in ks:
        for est in estimators:
            times, iters = [], []
            for i, tr in enumerate(trials):
                rng = np.random.default_rng([seed, i, k])
                S, s, _, _ = _corrupt(tr, k, "offset", 0.3, rng, True, "zero")
                t0 = time.perf_counter()
                e = local_estimate(tr.q, s, tr.q_nb[:k], S, estimator=est, model=model)
                times.append(time.perf_counter() - t0)
                iters.append(e.fit.n_iter)
            out[f"{est}|{k}"] = {"estimator": est, "k": k,
                                 "time_ms": _summary(np.array(times) * 1e3),
                                 "iterations": _summary(iters)}
    # The online path: kNN in the database + the K+1 point-wise fit + replacement.
    k = 100 if 100 in ks else ks[len(ks) // 2]
    times = []
    for tr in trials:
        t0 = time.perf_counter()
        db.estimate(tr.q, tr.s, k, model=model)
        times.append(time.perf_counter() - t0)
    out["db_estimate_gm"] = {"k": k, "time_ms": _summary(np.array(times) * 1e3)}
    reps = max(1, batch_queries // len(trials))
    Q = np.tile(np.array([t.q for t in trials]), (reps, 1))
    S = np.tile(np.array([t.s for t in trials]), (reps, 1))
    idx, _ = db.neighbours_batch(Q, k)
    t0 = time.perf_counter()
    local_estimate_batch(Q, S, db.q[idx], db.s[idx], model=model)
    dt = time.perf_counter() - t0
    out["batch_queries_per_s"] = len(Q) / dt
    t0 = time.perf_counter()
    db.estimate_batch(Q, S, k, model=model)
    out["db_estimate_batch_queries_per_s"] = len(Q) / (time.perf_counter() - t0)
    out["batch_size"] = len(Q)
    return out


def _peers(trials: list[Trial], k: int, fractions: Sequence[float], types: Sequence[str],
           names: Sequence[str], seed: int, lost_value: str,
           clean_nu: dict[str, float]) -> dict[str, Any]:
    """The peers (statsmodels, scikit-learn) on the same corrupted neighbourhoods."""
    from uvsopt.runners.peers import PEERS

    out: dict[str, Any] = {}
    for name in names:
        if name not in PEERS:
            raise ScenarioError(f"experiment.peers_list entries must be in {sorted(PEERS)}: "
                                f"{name!r}")
        fit = PEERS[name]()
        clean = np.array([_errors(fit(t.q, t.q_nb[:k], t.s_nb[:k]), t) for t in trials])
        base, base_true = np.nanmedian(clean, axis=0)
        for kind in types:
            for f in fractions:
                nus, nus_true, times = [], [], []
                for i, tr in enumerate(trials):
                    rng = np.random.default_rng([seed, i, k, OUTLIER_TYPES.index(kind),
                                                 int(round(1000 * f))])
                    S, _, _, _ = _corrupt(tr, k, kind, f, rng, False, lost_value)
                    t0 = time.perf_counter()
                    J = fit(tr.q, tr.q_nb[:k], S)
                    times.append(time.perf_counter() - t0)
                    nus.append(_errors(J, tr)[0])
                    nus_true.append(_errors(J, tr)[1])
                out[f"{name}|{k}|{kind}|{f:g}"] = {
                    "peer": name, "k": k, "type": kind, "fraction": f,
                    "normalized_error_orth": _summary(np.array(nus) / base),
                    "normalized_error_true": _summary(np.array(nus_true) / base_true),
                    "normalized_error_vs_gm_clean": _summary(np.array(nus) / clean_nu["gm"])
                    if "gm" in clean_nu else None,
                    "time_ms": _summary(np.array(times) * 1e3),
                }
    return out


def _replacement(trials: list[Trial], k: int, fractions: Sequence[float], types: Sequence[str],
                 estimators: Sequence[str], replacements: Sequence[str], seed: int,
                 clean_nu: dict[str, float], lost_value: str, model: str = "auto",
                 per_point: bool = False, min_seen: int = WELL_SEEN_ROWS) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for kind in types:
        for f in fractions:
            for est in estimators:
                for repl in replacements:
                    det, fp, rep_err, norm, qdet, det_seen = [], [], [], [], [], []
                    widened = []
                    for i, tr in enumerate(trials):
                        key = [seed, i, OUTLIER_TYPES.index(kind), int(round(1000 * f))]
                        rng = np.random.default_rng(key)
                        pool_rng = np.random.default_rng([*key, 1]) if per_point else None
                        S, s, mask, qmask = _corrupt(tr, k, kind, f, rng, True, lost_value,
                                                     pool_rng)
                        e: LocalEstimate | PointNeighbourhoodEstimate
                        if per_point:
                            e = local_estimate_per_point(tr.q, s, tr.q_nb[:len(S)], S, k,
                                                         min_seen=min_seen, estimator=est,
                                                         replacement=repl, model=model)
                            # Each point over its own rows (m, k), then the query.
                            sel = (e.rows, np.arange(mask.shape[1])[:, None])
                            labels = ~e.inliers.T  # (k+1, m)
                            truth = np.vstack([mask[sel].T, qmask[None]])
                            own = S.reshape(len(S), -1, 2)[sel]  # (m, k, 2)
                            rows = np.vstack([own.transpose(1, 0, 2).reshape(k, -1), s[None]])
                            widened.append(float(e.widened.mean()))
                        else:
                            S = S[:k]
                            shared = local_estimate(tr.q, s, tr.q_nb[:k], S, estimator=est,
                                                    replacement=repl, model=model)
                            labels = ~shared.fit.inliers  # (K+1, m): query last
                            e = shared
                            truth = np.vstack([mask, qmask[None]])
                            rows = np.vstack([S, s[None]])
                        # False positives among the points the tracker reported: an
                        # out-of-view (NaN) point has no reading to label.
                        tracked = np.isfinite(rows.reshape(len(rows), -1, 2)).all(axis=-1)
                        if truth.any():
                            det.append(float(labels[truth].mean()))
                            # The same, where every corrupted point is tracked in enough rows
                            # to be told from its outliers (a point seen by few neighbours
                            # leaves its fit fewer clean rows than unknowns plus a margin).
                            seen = tracked[:, truth.any(axis=0)].sum(axis=0).min()
                            if seen >= WELL_SEEN_ROWS:
                                det_seen.append(det[-1])
                        clean_pts = ~truth & tracked
                        if clean_pts.any():
                            fp.append(float(labels[clean_pts].mean()))
                        if not qmask.any():  # a query with no tracked point
                            continue
                        qdet.append(float(e.outlier_points[qmask].mean()))
                        p = int(np.flatnonzero(qmask)[0])
                        rep_err.append(float(np.linalg.norm(
                            e.s[2 * p:2 * p + 2] - tr.s_true[2 * p:2 * p + 2])))
                        norm.append(_errors(e.J, tr)[0] / clean_nu[est])
                    out[f"{est}|{repl}|{kind}|{f:g}"] = {
                        "estimator": est, "replacement": repl, "type": kind, "fraction": f,
                        "detection_rate": _summary(det),
                        "query_detection_rate": _summary(qdet),
                        "detection_rate_well_seen": _summary(det_seen),
                        "false_positive_rate": _summary(fp),
                        "replacement_error_px": _summary(rep_err),
                        "normalized_error_orth": _summary(norm),
                        "widened_points": _summary(widened),
                    }
    return out


def judge_bars(mode: str, exp: dict[str, Any], metrics: dict[str, Any]) -> list[str]:
    """Every condition of a finished experiment that misses its bar (empty: success).

    Parameters
    ----------
    mode : str
        The experiment mode (:data:`MODES`).
    exp : dict
        The experiment settings (the ``bar_*`` keys of :data:`DEFAULTS`).
    metrics : dict
        The run's metrics (``grid``, ``replacement`` or ``timing``).
    """
    est = exp["estimators"][0]
    bar, f_max = exp["bar_normalized_error"], exp["bar_fraction"] + 1e-9
    fails: list[str] = []

    def check(name: str, value: float | None, limit: float, above: bool = False) -> None:
        if value is None or not np.isfinite(value) or (value < limit if above else value > limit):
            fails.append(f"{name}: {value} {'<' if above else '>'} bar {limit:g}")

    if mode == "timing":
        check(f"{est} db.estimate median time (ms)",
              metrics["timing"]["db_estimate_gm"]["time_ms"]["median"], exp["bar_time_ms"])
    elif mode == "replacement":
        repl = exp["replacements"][0]
        for r in metrics["replacement"].values():
            if r["estimator"] != est or r["replacement"] != repl or r["fraction"] > f_max:
                continue
            tag = f"{est}/{repl} {r['type']} {r['fraction']:g}"
            check(f"{tag} normalized error", r["normalized_error_orth"]["median"], bar)
            check(f"{tag} detection rate", r["detection_rate"]["mean"],
                  exp["bar_detection_rate"], above=True)
            check(f"{tag} replacement error (px)", r["replacement_error_px"]["median"],
                  exp["bar_replacement_error_px"])
    else:
        for g in metrics["grid"].values():
            if (g["estimator"] != est or g["type"] == "clean" or g["fraction"] > f_max
                    or (mode == "vs_k" and g["k"] < exp["bar_k_min"])):
                continue
            check(f"{est} K={g['k']} {g['type']} {g['fraction']:g} normalized error",
                  g["normalized_error_orth"]["median"], bar)
    return fails


def _judged(mode: str, exp: dict[str, Any], metrics: dict[str, Any]) -> dict[str, Any]:
    fails = judge_bars(mode, exp, metrics)
    metrics["success"] = not fails
    metrics["bar_failures"] = fails
    metrics["bars"] = {k: v for k, v in exp.items() if k.startswith("bar_")}
    return metrics


def run(cfg: dict[str, Any], *, seed: int, out_dir: Path, view: bool = False,
        progress: bool = False, sweep: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run one Jacobian experiment; write its figure; return metrics.

    ``sweep`` passes ``workers`` / ``dask`` to :func:`uvsopt.sweep.map_trials` for the accuracy
    trials (the timing mode always runs serially: it measures time).
    """
    exp = experiment_settings(cfg)
    if exp["lost_value"] not in ("zero", "nan"):
        raise ScenarioError(f"experiment.lost_value must be 'zero' or 'nan', got "
                            f"{exp['lost_value']!r}")
    world, q0 = build_world(cfg)
    exploration = explore(world, q0, exp["radius"], exp["samples"],
                          joint_noise=cfg["robot"]["joint_noise"],
                          rng=np.random.default_rng([seed, 7]), progress=progress)
    db, _ = exploration.databases()
    mode = exp["mode"]
    ks = sorted(set(exp["ks"])) if mode in ("vs_k", "timing") else [exp["k"]]
    per_point = mode == "replacement" and exp["neighbourhood"] == "per_point"
    pool = exp["pool_factor"] * max(ks) if per_point else None
    trials = draw_trials(world, db, q0, exp, max(ks), seed, progress, pool)
    metrics: dict[str, Any] = {"mode": mode, "trials": len(trials), "database_samples": len(db),
                               "explored_radius_rad": exp["radius"],
                               "lost_value": exp["lost_value"]}
    if mode == "timing":
        metrics["timing"] = _timing(trials, db, ks, exp["estimators"], seed,
                                    exp["batch_queries"], exp["model"])
        plots.timing_figure(out_dir / "jacobian_timing", metrics["timing"], ks,
                            exp["estimators"], title=f"{cfg['name']}: time per estimate vs K")
        return _judged(mode, exp, metrics)
    if mode == "replacement":
        clean = _accuracy_grid(trials, [exp["k"]], [0.0], [], exp["estimators"], seed,
                               model=exp["model"])
        clean_nu = {e: clean[f"{e}|{exp['k']}|clean|0"]["nu_orth"]["median"]
                    for e in exp["estimators"]}
        fr = [f for f in exp["fractions"] if f > 0]
        metrics["replacement"] = _replacement(trials, exp["k"], fr, exp["types"],
                                              exp["estimators"], exp["replacements"], seed,
                                              clean_nu, exp["lost_value"], exp["model"],
                                              per_point, exp["min_seen"])
        plots.replacement_figure(out_dir / "outlier_replacement", metrics["replacement"],
                                 exp["types"], fr, exp["estimators"][0], exp["replacements"],
                                 title=f"{cfg['name']}: outlier detection and replacement")
        return _judged(mode, exp, metrics)
    fractions = [exp["fraction"]] if mode == "vs_k" else exp["fractions"]
    grid = _accuracy_grid(trials, ks, fractions, exp["types"], exp["estimators"], seed,
                          exp["lost_value"], sweep, exp["model"])
    metrics["grid"] = grid
    if mode == "vs_k":
        plots.error_vs_figure(out_dir / "jacobian_vs_k", grid, "k", ks, exp["types"],
                              exp["estimators"], fixed=exp["fraction"],
                              title=f"{cfg['name']}: Jacobian error vs K, "
                                    f"{exp['fraction']:.0%} outliers")
    elif mode == "vs_outliers":
        plots.error_vs_figure(out_dir / "jacobian_vs_outliers", grid, "fraction",
                              exp["fractions"], exp["types"], exp["estimators"], fixed=exp["k"],
                              title=f"{cfg['name']}: Jacobian error vs outlier fraction, "
                                    f"K = {exp['k']}")
    else:
        fr = [f for f in exp["fractions"] if f > 0]
        if exp["peers"]:
            n = min(exp["peer_trials"], len(trials))
            clean_nu = {e: grid[f"{e}|{exp['k']}|clean|0"]["nu_orth"]["median"]
                        for e in exp["estimators"]}
            metrics["peers"] = _peers(trials[:n], exp["k"], fr, exp["types"],
                                      exp["peers_list"], seed, exp["lost_value"], clean_nu)
            metrics["peer_trials"] = n
        for metric, suffix in (("normalized_error_orth", ""), ("normalized_error_true",
                                                                 "_true_jacobian")):
            plots.estimator_boxes(out_dir / f"estimator_comparison{suffix}", grid,
                                  exp["types"], fr, exp["estimators"], exp["k"],
                                  title=f"{cfg['name']}: M-estimators compared",
                                  peers=metrics.get("peers"), metric=metric)
    return _judged(mode, exp, metrics)
