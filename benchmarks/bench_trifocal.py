"""Speed and accuracy of trifocal tensor estimation (the bar: 0.5 ms for 7 triplets).

Median times, as ratios against a plain unnormalised linear DLT (pixel coordinates, 4
equations per triplet, no constraints) timed in the same run on the same data. Times are CPU
seconds of this process (``time.process_time``): the code is single-threaded, and on a shared
machine wall-clock time mostly measures the neighbours (``--clock wall`` for wall-clock).

- ``estimate_tensor`` on 7 triplets: normalised linear algorithm + constraint enforcement
  (bar: 0.5 ms), and with the Gold Standard refinement;
- ``six_point_tensors`` on 6 triplets (bar: 0.5 ms);
- ``estimate_tensor(ransac=True)`` on 200 triplets with 0.5 px noise and 30 % mismatches
  (bar: 50 ms), the baseline the DLT on the same 200;
- ``tensor_features`` of one frame of 8 points, by resection and by re-estimation;

and the accuracy behind them: the median transfer error (pixels, noisy views 1 and 2 into
view 3, against the noise-free points) of the 200-triplet RANSAC estimate, next to the true
tensor's on the same noisy points (the transfer amplifies noise by a factor set by the
geometry, so that is the floor) and the DLT's, and the largest element error of the unit-norm
tensor from 7 noise-free triplets.

Usage: ``python benchmarks/bench_trifocal.py [--quick] [--out results.json]``
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from uvsopt.trifocal import (
    estimate_tensor,
    fixed_normalization,
    six_point_tensors,
    tensor_features,
    tensor_from_cameras,
    transfer_point,
)

K = np.array([[800.0, 0.0, 320.0], [0.0, 800.0, 240.0], [0.0, 0.0, 1.0]])
BARS = {"estimate 7": 0.5e-3, "six-point 6": 0.5e-3, "ransac 200": 50e-3}


def rotation(v: np.ndarray) -> np.ndarray:
    theta = np.linalg.norm(v)
    k = v / theta
    S = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * S + (1 - np.cos(theta)) * S @ S


def configuration(rng: np.random.Generator, n: int) -> tuple[list[np.ndarray], np.ndarray]:
    """Three cameras 2-3 m from a box of points, and the noise-free pixels (3, n, 2)."""
    cams = [
        K @ np.column_stack([rotation(rng.uniform(-0.15, 0.15, 3)), rng.uniform(-0.3, 0.3, 3)])
        for _ in range(3)
    ]
    X = np.column_stack([rng.uniform(-0.6, 0.6, (n, 2)), rng.uniform(2, 3, n), np.ones(n)])
    x = np.array([(X @ P.T)[:, :2] / (X @ P.T)[:, 2:] for P in cams])
    return cams, x


def with_mismatches(rng: np.random.Generator, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    noisy = x + rng.normal(0.0, 0.5, x.shape)
    bad = rng.permutation(x.shape[1])[: int(0.3 * x.shape[1])]
    for k in bad:
        noisy[rng.integers(3), k] = rng.uniform([0, 0], [640, 480])
    good = np.ones(x.shape[1], bool)
    good[bad] = False
    return noisy, good


def dlt_unnormalized(x1: np.ndarray, x2: np.ndarray, x3: np.ndarray) -> np.ndarray:
    """The baseline: point-point-point equations in pixels, null vector by SVD, nothing else."""
    rows = []
    for a, b, c in zip(x1, x2, x3, strict=True):
        ya, yb, yc = np.append(a, 1.0), np.append(b, 1.0), np.append(c, 1.0)
        Sb = np.array([[0, -yb[2], yb[1]], [yb[2], 0, -yb[0]]])
        Sc = np.array([[0, yc[2], -yc[1]], [-yc[2], 0, yc[0]]])
        for s in range(2):
            for t in range(2):
                rows.append(np.einsum("i,q,r->iqr", ya, Sb[s], Sc[t]).ravel())
    return np.linalg.svd(np.array(rows))[2][-1].reshape(3, 3, 3)


CLOCK: Callable[[], float] = time.process_time


def median_time(fns: list[Callable[[], Any]], repeat: int) -> list[float]:
    """Median seconds of each function, calls interleaved so load drifts hit all alike."""
    times: list[list[float]] = [[] for _ in fns]
    for _ in range(repeat):
        for fn, ts in zip(fns, times, strict=True):
            t0 = CLOCK()
            fn()
            ts.append(CLOCK() - t0)
    return [float(np.median(ts)) for ts in times]


def result(name: str, value: float, unit: str, baseline: str, baseline_value: float) -> dict:
    return {
        "name": name,
        "value": value,
        "unit": unit,
        "baseline": baseline,
        "baseline_value": baseline_value,
        "ratio": value / baseline_value if baseline_value else None,
    }


def unit_tensor(T: np.ndarray) -> np.ndarray:
    T = T / np.linalg.norm(T)
    return T * np.sign(T.flat[np.argmax(np.abs(T))])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    parser.add_argument("--out", help="write the results as JSON to this file")
    parser.add_argument("--clock", choices=["cpu", "wall"], default="cpu")
    args = parser.parse_args(argv)
    global CLOCK
    CLOCK = time.process_time if args.clock == "cpu" else time.perf_counter
    repeat = 200 if args.quick else 2000
    repeat_ransac = 10 if args.quick else 60
    rng = np.random.default_rng(2010)
    results = []

    small = [configuration(rng, 7) for _ in range(20)]
    it = iter(range(10**9))

    def pick() -> tuple[list[np.ndarray], np.ndarray]:
        return small[next(it) % len(small)]

    def ours7() -> None:
        estimate_tensor(*pick()[1])

    def gold7() -> None:
        estimate_tensor(*pick()[1], refine=True)

    def six6() -> None:
        six_point_tensors(*pick()[1][:, :6])

    def dlt7() -> None:
        dlt_unnormalized(*pick()[1])

    frames = [configuration(rng, 8)[1] for _ in range(20)]
    norms = [fixed_normalization(x[0], x[2]) for x in frames]
    jt = iter(range(10**9))

    def features(method: str) -> Callable[[], Any]:
        def run() -> None:
            k = next(jt) % len(frames)
            tensor_features(*frames[k], norms[k], method=method)

        return run

    t7, tg, t6, td, tr, te = median_time(
        [ours7, gold7, six6, dlt7, features("resection"), features("estimate")], repeat
    )
    base = "unnormalised DLT, 7 triplets"
    results.append(result("estimate_tensor, 7 triplets (linear + constraints)", t7, "s", base, td))
    results.append(result("estimate_tensor, 7 triplets, refine=True", tg, "s", base, td))
    results.append(result("six_point_tensors, 6 triplets", t6, "s", base, td))
    results.append(result("tensor_features, 8 points, resection", tr, "s", base, td))
    results.append(result("tensor_features, 8 points, re-estimation", te, "s", base, td))

    errors = [
        np.abs(unit_tensor(estimate_tensor(*x)) - unit_tensor(tensor_from_cameras(*c))).max()
        for c, x in small
    ]
    errors_dlt = [
        np.abs(unit_tensor(dlt_unnormalized(*x)) - unit_tensor(tensor_from_cameras(*c))).max()
        for c, x in small
    ]
    results.append(
        result("largest element error, 7 noise-free triplets", float(max(errors)), "1",
               "unnormalised DLT", float(max(errors_dlt)))
    )

    big = []
    for seed in range(repeat_ransac):
        cams, x = configuration(np.random.default_rng(seed), 200)
        noisy, good = with_mismatches(np.random.default_rng(10_000 + seed), x)
        big.append((cams, x, noisy, good))
    fits: list[np.ndarray] = []
    dlts: list[np.ndarray] = []
    times_r, times_d = [], []
    # Not interleaved: the DLT's SVD of an 800 x 27 matrix wakes OpenBLAS's thread pool, whose
    # spinning threads then eat into (and bill to) whatever runs next.
    for seed, (_, _, noisy, _) in enumerate(big):
        t0 = CLOCK()
        fits.append(estimate_tensor(noisy[0], noisy[1], noisy[2], ransac=True, rng=seed))
        times_r.append(CLOCK() - t0)
    for _, _, noisy, _ in big:
        t0 = CLOCK()
        dlts.append(dlt_unnormalized(*noisy))
        times_d.append(CLOCK() - t0)
    results.append(
        result("estimate_tensor ransac=True, 200 triplets, 30 % mismatches", float(
            np.median(times_r)), "s", "unnormalised DLT, same 200", float(np.median(times_d)))
    )
    results.append(
        result("slowest RANSAC data set", float(np.max(times_r)), "s",
               "unnormalised DLT, same 200", float(np.median(times_d)))
    )

    def transfer_error(T: np.ndarray, x: np.ndarray, noisy: np.ndarray, good: np.ndarray) -> float:
        moved = transfer_point(T, noisy[0][good], noisy[1][good])
        return float(np.median(np.linalg.norm(moved - x[2][good], axis=1)))

    truths = [tensor_from_cameras(*c) for c, _, _, _ in big]
    err_r, err_d, err_t = (
        np.array([transfer_error(T, x, n, g) for T, (_, x, n, g) in zip(Ts, big, strict=True)])
        for Ts in (fits, dlts, truths)
    )
    results.append(
        result("median inlier transfer error, RANSAC 200 (median over data sets)",
               float(np.median(err_r)), "px", "true tensor", float(np.median(err_t)))
    )
    results.append(
        result("same, unnormalised DLT on all 200", float(np.median(err_d)), "px",
               "true tensor", float(np.median(err_t)))
    )
    results.append(
        result("worst data set: RANSAC error minus the true tensor's", float(
            np.max(err_r - err_t)), "px", "true tensor's error there", float(
            err_t[np.argmax(err_r - err_t)]))
    )
    results.append(
        result("data sets where RANSAC's median error is >= 1 px", float(np.sum(err_r >= 1)),
               "data sets", "... where the true tensor's is", float(np.sum(err_t >= 1)))
    )

    print(f"{'measurement':<66} {'value':>11} {'baseline':>11} {'ratio':>8}")
    for r in results:
        scale = 1e3 if r["unit"] == "s" else 1.0
        unit = "ms" if r["unit"] == "s" else r["unit"]
        print(
            f"{r['name']:<66} {r['value'] * scale:>8.4g} {unit:<2} "
            f"{r['baseline_value'] * scale:>8.4g} {unit:<2} "
            + ("     n/a" if r["ratio"] is None else f"{r['ratio']:>8.3g}")
        )
    if args.out:
        meta = {
            "machine": platform.platform(),
            "python": platform.python_version(),
            "numpy": np.__version__,
            "clock": args.clock,
            "bars_s": BARS,
            "repeat": repeat,
            "ransac_data_sets": repeat_ransac,
        }
        with open(args.out, "w") as fh:
            json.dump({"results": results, "meta": meta}, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
