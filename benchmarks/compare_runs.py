"""Run a fixed set of scenarios, or compare two such sets: did a change leave behaviour alone?

``run OUT`` runs seeds 0-2 of the scenarios whose full runs a refactoring must not change and the
quick mode (the test suite's ``QUICK`` overrides) of every other shipped scenario, each through
``python -m uvsopt.cli`` in a fresh interpreter, writing ``OUT/<scenario>/seed<k>/metrics.json``.
Set ``PYTHONPATH`` to a checkout to run that checkout's code, e.g. a ``git worktree`` of the
commit before a change.

``compare OLD NEW`` reads both trees and reports, for each run, whether the metrics agree once
the timing keys are removed: statuses, step counts and every other integer or string exactly,
floating-point numbers within a relative tolerance (``--rtol``, default 1e-9), so a change that
only reorders floating-point operations passes. Exit status 1 when any run differs.

Examples
--------
    git worktree add /tmp/old <commit>
    PYTHONPATH=/tmp/old python benchmarks/compare_runs.py run runs/compare/old
    python benchmarks/compare_runs.py run runs/compare/new
    python benchmarks/compare_runs.py compare runs/compare/old runs/compare/new
    python benchmarks/compare_runs.py run runs/compare/new --only planning_wam4  # one scenario
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import subprocess
import sys
import time
import tomllib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

#: Scenarios compared on full runs of seeds 0-2.
FULL = ("servo_outliers", "servo_fov", "servo_occlusion_local", "servo_small_memory",
        "occlusion_demo", "planning_wam4", "trifocal_t1", "trifocal_t5")
FULL_SEEDS = (0, 1, 2)

#: Keys that hold wall-clock measurements, which no seed can fix.
TIMING_KEY = re.compile(r"(^|_)time_((median|max)_)?(ms|s)$|_per_s$|(^|_)times?$")


@dataclass(frozen=True)
class Run:
    """One scenario run of the comparison set."""

    scenario: str
    seed: int
    overrides: tuple[str, ...]

    @property
    def folder(self) -> str:
        return f"{self.scenario}/seed{self.seed}"


def quick_overrides() -> dict[str, list[str]]:
    """The test suite's quick-mode overrides per scenario kind (``tests/test_determinism.py``)."""
    text = (REPO / "tests" / "test_determinism.py").read_text()
    start = text.index("QUICK: dict[str, list[str]] = ")
    end = text.index("\n}\n", start) + 2
    return eval(text[start + len("QUICK: dict[str, list[str]] = "):end])  # noqa: S307


def comparison_set(only: tuple[str, ...] = ()) -> list[Run]:
    """The runs that ``run`` makes: full seeds 0-2 of FULL, quick seed 0 of the others (of the
    scenarios in ``only``, when given)."""
    quick = quick_overrides()
    runs = []
    for path in sorted((REPO / "scenarios").glob("*.toml")):
        name = path.stem
        if only and name not in only:
            continue
        if name in FULL:
            runs += [Run(name, seed, ()) for seed in FULL_SEEDS]
        else:
            kind = tomllib.loads(path.read_text())["kind"]
            runs.append(Run(name, 0, tuple(quick[kind])))
    return runs


def run_one(run: Run, out: Path) -> tuple[Run, float, str]:
    """Run one scenario in a fresh interpreter; its wall time and stderr tail on failure."""
    folder = out / run.folder
    cmd = [sys.executable, "-m", "uvsopt.cli", "run", run.scenario, "--seed", str(run.seed),
           "--out", str(folder)]
    for item in run.overrides:
        cmd += ["--set", item]
    env = dict(os.environ, PYTHONHASHSEED="0", MPLBACKEND="Agg", OMP_NUM_THREADS="1",
               OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=folder.parent.parent, env=env, capture_output=True,
                          text=True, check=False)
    error = "" if proc.returncode == 0 else proc.stderr[-2000:]
    return run, time.perf_counter() - t0, error


def strip_timing(x: object) -> object:
    """``x`` without the timing keys, at any depth."""
    if isinstance(x, dict):
        return {k: strip_timing(v) for k, v in x.items() if not TIMING_KEY.search(k)}
    if isinstance(x, list):
        return [strip_timing(v) for v in x]
    return x


def differences(a: object, b: object, rtol: float, path: str = "") -> list[str]:
    """Where ``a`` and ``b`` disagree: exact for all but floats, ``rtol`` for floats."""
    where = path or "metrics"
    if isinstance(a, float) and isinstance(b, float | int) and not isinstance(b, bool) or (
            isinstance(b, float) and isinstance(a, int) and not isinstance(a, bool)):
        fa, fb = float(a), float(b)
        if math.isnan(fa) and math.isnan(fb) or fa == fb:
            return []
        if math.isfinite(fa) and math.isfinite(fb) and abs(fa - fb) <= rtol * max(abs(fa),
                                                                                  abs(fb)):
            return []
        return [f"{where}: {a!r} != {b!r}"]
    if type(a) is not type(b):
        return [f"{where}: {a!r} != {b!r}"]
    if isinstance(a, dict):
        out = []
        for k in sorted(a.keys() | b.keys()):
            if k not in a or k not in b:
                out.append(f"{path}.{k}: present in only one run")
            else:
                out += differences(a[k], b[k], rtol, f"{path}.{k}")
        return out
    if isinstance(a, list):
        if len(a) != len(b):
            return [f"{where}: lengths {len(a)} != {len(b)}"]
        out = []
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            out += differences(x, y, rtol, f"{path}[{i}]")
        return out
    return [] if a == b else [f"{where}: {a!r} != {b!r}"]


def command_run(out: Path, workers: int, only: tuple[str, ...] = ()) -> int:
    runs = comparison_set(only)
    out.mkdir(parents=True, exist_ok=True)
    for run in runs:
        (out / run.folder).parent.mkdir(parents=True, exist_ok=True)
    failed = 0
    with ThreadPoolExecutor(max_workers=workers) as pool:
        for run, wall, error in pool.map(lambda r: run_one(r, out), runs):
            print(f"{run.folder:40s} {wall:7.1f} s {'FAILED' if error else 'ok'}", flush=True)
            if error:
                failed += 1
                print(error, file=sys.stderr)
    return 1 if failed else 0


def command_compare(old: Path, new: Path, rtol: float, only: tuple[str, ...] = ()) -> int:
    n_diff = 0
    for run in comparison_set(only):
        a, b = old / run.folder / "metrics.json", new / run.folder / "metrics.json"
        if not a.exists() or not b.exists():
            print(f"{run.folder:40s} MISSING ({'old' if not a.exists() else 'new'})")
            n_diff += 1
            continue
        diff = differences(strip_timing(json.loads(a.read_text())),
                           strip_timing(json.loads(b.read_text())), rtol)
        print(f"{run.folder:40s} {'identical' if not diff else f'{len(diff)} differences'}")
        for line in diff[:10]:
            print(f"    {line}")
        n_diff += bool(diff)
    print(f"{n_diff} of {len(comparison_set(only))} runs differ (rtol {rtol:g})")
    return 1 if n_diff else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run the comparison set into OUT")
    r.add_argument("out", type=Path)
    r.add_argument("--workers", type=int, default=2)
    c = sub.add_parser("compare", help="compare two runs of the comparison set")
    c.add_argument("old", type=Path)
    c.add_argument("new", type=Path)
    c.add_argument("--rtol", type=float, default=1e-9)
    for p in (r, c):
        p.add_argument("--only", action="append", default=[], metavar="SCENARIO",
                       help="only this scenario's runs (repeatable)")
    args = parser.parse_args(argv)
    if args.command == "run":
        return command_run(args.out.resolve(), args.workers, tuple(args.only))
    return command_compare(args.old, args.new, args.rtol, tuple(args.only))


if __name__ == "__main__":
    sys.exit(main())
